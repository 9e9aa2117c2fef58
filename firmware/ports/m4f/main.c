/* Cortex-M4F port (QEMU mps2-an386, semihosting; the int8 image also for the FPU-free Cortex-M3, mps2-an385):
 * boot self-test, then the golden vectors of nc_vectors_in.bin (in QEMU's working directory, read through
 * semihosting) into nc_vectors_out.bin, and the instruction-count estimate of one inference from SysTick under
 * -icount. Prints one line per result. */
#include <stdio.h>

#include "nc_model.h"
#include "nc_policy.h"
#include "nc_vectors.h"
#if NC_MODEL_VARIANT_INT8
#include "nc_policy_int8.h"
#endif

extern void initialise_monitor_handles(void);

#define SYST_CSR (*(volatile unsigned int *)0xE000E010u)
#define SYST_RVR (*(volatile unsigned int *)0xE000E014u)
#define SYST_CVR (*(volatile unsigned int *)0xE000E018u)

static unsigned int nc_ticks_of(void (*fn)(void))
{
    SYST_RVR = 0x00FFFFFFu;
    SYST_CVR = 0;
    SYST_CSR = 5u; /* enabled, processor clock, no interrupt */
    unsigned int start = SYST_CVR;
    fn();
    unsigned int stop = SYST_CVR;
    SYST_CSR = 0;
    return (start - stop) & 0x00FFFFFFu; /* counts down */
}

#if NC_MODEL_VARIANT_INT8
static volatile int32_t nc_sink; /* an integer: no float conversion in the count of an FPU-free image */
#else
static volatile float nc_sink;
#endif

#define NC_TIMING_REPS 16

static void nc_timed_inferences(void)
{
    for (int rep = 0; rep < NC_TIMING_REPS; rep++) {
#if NC_MODEL_VARIANT_INT8
        int32_t command[NC_CMD_SIZE];
        nc_policy_command_q16(nc_model_selftest_obs_q16[rep % NC_MODEL_SELFTEST_N], command);
#else
        float command[NC_CMD_SIZE];
        nc_policy_command(nc_model_selftest_obs[rep % NC_MODEL_SELFTEST_N], command);
#endif
        nc_sink = command[0];
    }
}

static void nc_calibration_loop(void)
{
    /* 1000 iterations of a 4-instruction loop body (subs, bne + 2 nops) as the tick/instruction ratio */
    __asm__ volatile("mov r0, #1000\n1:\n\tnop\n\tnop\n\tsubs r0, r0, #1\n\tbne 1b" ::: "r0", "cc");
}

int main(void)
{
    initialise_monitor_handles();
    uint32_t worst = 0;
    nc_selftest_result r = nc_policy_selftest(NC_POLICY_SELFTEST_MAX_ULP, &worst);
    printf("selftest %s result %d worst %lu variant %s fingerprint %s\n", r == NC_SELFTEST_OK ? "ok" : "FAILED",
           (int)r, (unsigned long)worst, nc_policy_variant(), nc_policy_fingerprint());
#if NC_MODEL_VARIANT_INT8
    printf("kernel %s\n", nc_policy_kernel());
#endif
    printf("ticks calibration_4000_instructions %u inferences_%d %u\n", nc_ticks_of(nc_calibration_loop),
           NC_TIMING_REPS, nc_ticks_of(nc_timed_inferences));
    long n = nc_vectors_run("nc_vectors_in.bin", "nc_vectors_out.bin");
    printf("vectors %ld\n", n);
    return r == NC_SELFTEST_OK && n >= 0 ? 0 : 1;
}
