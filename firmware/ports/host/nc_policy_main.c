/* Host port of the policy runtime for tests and benchmarks:
 *   nc_policy selftest            boot self-test (checksum + embedded vectors), exit 0 when it passes
 *   nc_policy vectors IN OUT      golden vectors (see core/nc_vectors.c)
 *   nc_policy info                variant, fingerprint, sizes, kernel (int8: the dense layer this build runs)
 */
#include <stdio.h>
#include <string.h>

#include "nc_model.h"
#include "nc_policy.h"
#include "nc_vectors.h"
#if NC_MODEL_VARIANT_INT8
#include "nc_policy_int8.h"
#endif

int main(int argc, char **argv)
{
    if (argc == 2 && strcmp(argv[1], "selftest") == 0) {
        uint32_t worst = 0;
        nc_selftest_result r = nc_policy_selftest(0, &worst);
        printf("selftest %s: result %d, worst %u\n", r == NC_SELFTEST_OK ? "ok" : "FAILED", (int)r, (unsigned)worst);
        return r == NC_SELFTEST_OK ? 0 : 1;
    }
    if (argc == 4 && strcmp(argv[1], "vectors") == 0) {
        long n = nc_vectors_run(argv[2], argv[3]);
        if (n < 0) {
            fprintf(stderr, "nc_policy: cannot read %s or write %s\n", argv[2], argv[3]);
            return 1;
        }
        printf("vectors %ld\n", n);
        return 0;
    }
    if (argc == 2 && strcmp(argv[1], "info") == 0) {
        printf("variant %s\nfingerprint %s\nmacs %d\nflash_bytes %d\nram_bytes %d\n", nc_policy_variant(),
               nc_policy_fingerprint(), NC_MODEL_MACS, NC_MODEL_FLASH_BYTES, NC_MODEL_RAM_BYTES);
#if NC_MODEL_VARIANT_INT8
        printf("kernel %s\n", nc_policy_kernel());
#endif
        return 0;
    }
    fprintf(stderr, "usage: %s selftest | vectors IN OUT | info\n", argv[0]);
    return 2;
}
