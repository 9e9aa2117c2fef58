/* netcatch policy kernels: observation (24 floats) -> command (collective thrust m/s^2, body rates rad/s).
 *
 * Two reference kernels share this interface: nc_policy_float.c (float32, bit-exact against batch-1
 * jax.jit on x86-64) and nc_policy_int8.c (integer-only inference, bit-exact against the numpy twin in
 * export/fixed_point.py everywhere). The constants come from an exported nc_model.h (netcatch export).
 * No heap, no recursion, static buffers sized at compile time, every loop bounded by a constant.
 */
#ifndef NC_POLICY_H
#define NC_POLICY_H

#include <stddef.h>
#include <stdint.h>

#define NC_OBS_SIZE 24
#define NC_CMD_SIZE 4

/* One dense layer, weights row-major [n_out][n_in] so each output's dot product is contiguous. min_safe_input:
 * 2^(-79 - e), e the binary exponent of the layer's smallest nonzero weight (at least FLT_MIN): a product of such
 * a weight and a nonzero input this large or larger is a multiple of 2^-125, so every partial sum is 0 or normal
 * (nc_policy_float.c then needs no flush in the sums). */
typedef struct {
    uint16_t n_in, n_out;
    uint8_t relu;
    const float *weights;
    const float *bias;
    float min_safe_input;
} nc_dense_f32;

typedef struct {
    uint16_t n_in, n_out;
    uint8_t relu;
    int32_t input_zero, output_zero; /* output_zero is the ReLU floor of hidden layers */
    const int8_t *weights;
    const int32_t *bias;
    const int32_t *m0;    /* Q31 multipliers, one per output channel */
    const int32_t *shift; /* right shifts 31 - e, one per output channel */
} nc_dense_i8;

/* A byte range the boot self-test checksums (every constant table of the model). */
typedef struct {
    const void *data;
    size_t size;
} nc_blob;

/* Self-test results (also the firmware's status detail). */
typedef enum {
    NC_SELFTEST_OK = 0,
    NC_SELFTEST_CRC_MISMATCH = 1,
    NC_SELFTEST_VECTOR_MISMATCH = 2
} nc_selftest_result;

/* The deployed, deterministic policy: command = box(tanh(mean(obs))). Never writes NaN, whatever the input (the
 * float kernel's ReLU maps NaN to 0, and a NaN mean, from sums overflowing to inf - inf, gives the box's centre);
 * a non-finite input is still the caller's failsafe to catch (nc_fc.c). The output is clipped into the action box. */
void nc_policy_command(const float obs[NC_OBS_SIZE], float command[NC_CMD_SIZE]);

/* The float kernel's self-test bound in ulp on targets other than the x86-64 reference (export.md section 4:
 * the portable tier); measured 0 on Cortex-M4F under QEMU, kept at 0 unless a port measures otherwise. */
#ifndef NC_POLICY_SELFTEST_MAX_ULP
#define NC_POLICY_SELFTEST_MAX_ULP 0
#endif

/* Checksum of the constant tables and of the layer descriptors' scalars (checked against their checksummed copy),
 * then, only where those pass, the embedded vectors (worst_ulp 0 otherwise); 0 when all pass. max_ulp bounds the
 * float kernel's difference from the recorded outputs (0 = bit-exact); the int8 kernel is always exact. */
nc_selftest_result nc_policy_selftest(uint32_t max_ulp, uint32_t *worst_ulp);

/* Model identity, for logs and for matching a firmware build against an export. */
const char *nc_policy_fingerprint(void);
const char *nc_policy_variant(void);

/* Integer-only entry of the int8 kernel: Q16 observations -> Q16 commands. */
void nc_policy_command_q16(const int32_t obs_q16[NC_OBS_SIZE], int32_t command_q16[NC_CMD_SIZE]);

uint32_t nc_crc32(uint32_t crc, const void *data, size_t size);
/* CRC-32 over a model's constant tables, in order (the self-test's checksum). */
uint32_t nc_crc32_blobs(const nc_blob *blobs, size_t count);
uint32_t nc_float_ulp_distance(float a, float b);

/* Floor division by 2^s (an arithmetic shift, written so that it does not rely on the compiler's
 * implementation-defined >> of negative numbers). */
static inline int64_t nc_shift_right_floor(int64_t v, int s)
{
    return v >= 0 ? (v >> s) : -(((-(v + 1)) >> s) + 1);
}

/* Round half away from zero of x * 2^16, x clipped to +-32767 (the float-to-Q16 step in front of the
 * int8 kernel; export/fixed_point.py obs_to_q16 does the same). Exact in double for every float. */
static inline int32_t nc_q16_from_float(float x)
{
    double v = (double)x;
    if (v != v) return 0; /* NaN never gets here through nc_fc.c; 0 keeps the kernel defined anyway */
    if (v > 32767.0) v = 32767.0;
    if (v < -32767.0) v = -32767.0;
    double scaled = v * 65536.0;
    int64_t mag = (int64_t)((scaled < 0.0 ? -scaled : scaled) + 0.5); /* truncation of >= 0 = floor */
    return (int32_t)(scaled < 0.0 ? -mag : mag);
}

#endif
