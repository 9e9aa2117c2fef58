/* Golden-vector runner shared by the host and the Cortex-M4F builds (stdio: a file on the host, the
 * host's files through semihosting on the target): reads observations, writes the policy's commands.
 * Float exports read and write float32; int8 exports read Q16 int32 observations and write Q16 commands.
 * Both little-endian raw arrays, 24 values per input, 4 per output.
 */
#include <stdio.h>

#include "nc_model.h"
#include "nc_policy.h"
#include "nc_vectors.h"

#define NC_VECTORS_CHUNK 256

long nc_vectors_run(const char *in_path, const char *out_path)
{
#if NC_MODEL_VARIANT_INT8
    static int32_t in[NC_VECTORS_CHUNK][NC_OBS_SIZE], out[NC_VECTORS_CHUNK][NC_CMD_SIZE];
#else
    static float in[NC_VECTORS_CHUNK][NC_OBS_SIZE], out[NC_VECTORS_CHUNK][NC_CMD_SIZE];
#endif
    FILE *fin = fopen(in_path, "rb");
    if (!fin) return -1;
    FILE *fout = fopen(out_path, "wb");
    if (!fout) {
        fclose(fin);
        return -1;
    }
    long total = 0;
    for (;;) {
        size_t n = fread(in, sizeof in[0], NC_VECTORS_CHUNK, fin);
        for (size_t i = 0; i < n; i++) {
#if NC_MODEL_VARIANT_INT8
            nc_policy_command_q16(in[i], out[i]);
#else
            nc_policy_command(in[i], out[i]);
#endif
        }
        if (n && fwrite(out, sizeof out[0], n, fout) != n) total = -1;
        if (total >= 0) total += (long)n;
        if (n < NC_VECTORS_CHUNK) break;
    }
    fclose(fin);
    if (fclose(fout) != 0) total = -1;
    return total;
}
