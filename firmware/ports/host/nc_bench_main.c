/* Host latency of one policy call (batch 1): nc_bench [calls_per_repeat] [repeats]
 * Prints the median and minimum nanoseconds per call over the repeats (CLOCK_MONOTONIC). */
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <time.h>

#include "nc_model.h"
#include "nc_policy.h"

static volatile int32_t nc_sink;

static double nc_now_ns(void)
{
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (double)t.tv_sec * 1e9 + (double)t.tv_nsec;
}

static int nc_compare(const void *a, const void *b)
{
    double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

int main(int argc, char **argv)
{
    long calls = argc > 1 ? atol(argv[1]) : 20000;
    int repeats = argc > 2 ? atoi(argv[2]) : 21;
    if (calls < 1 || repeats < 1 || repeats > 1001) {
        fprintf(stderr, "usage: %s [calls_per_repeat >= 1] [repeats 1..1001]\n", argv[0]);
        return 2;
    }
    static double per_call[1001];
    for (int r = 0; r < repeats; r++) {
        double start = nc_now_ns();
        for (long i = 0; i < calls; i++) {
#if NC_MODEL_VARIANT_INT8
            int32_t command[NC_CMD_SIZE];
            nc_policy_command_q16(nc_model_selftest_obs_q16[i % NC_MODEL_SELFTEST_N], command);
            nc_sink = command[0];
#else
            float command[NC_CMD_SIZE];
            nc_policy_command(nc_model_selftest_obs[i % NC_MODEL_SELFTEST_N], command);
            nc_sink = (int32_t)command[0];
#endif
        }
        per_call[r] = (nc_now_ns() - start) / (double)calls;
    }
    qsort(per_call, (size_t)repeats, sizeof per_call[0], nc_compare);
    printf("variant %s macs %d ns_per_call_median %.1f ns_per_call_min %.1f\n", nc_policy_variant(), NC_MODEL_MACS,
           per_call[repeats / 2], per_call[0]);
    return 0;
}
