/* Float32 reference kernel, bit-exact against batch-1 jax.jit (jax 0.10.2, XLA:CPU on x86-64 with FMA).
 *
 * The recipe (export.md section 4): each output is a sequential dot product from 0 with fmaf, the bias
 * added after it; ReLU as max(x, 0); tanh as XLA's rational approximation (fmaf Horner steps, its clamp
 * and small/large-argument branches); the box mapping as fmaf(0.5 (a + 1), high - low, low) then a clip.
 * XLA:CPU runs with x86's flush-to-zero and denormals-are-zero bits set, so every operation of the dense
 * layers flushes here as it does there, in code, whatever the FPU's own mode: the inputs (the exporter
 * flushes the weights), each fmaf partial sum, the bias add. The tanh and the box mapping need no flush:
 * their arguments are normal or zero and XLA's tanh returns a small argument unchanged.
 * Build with -ffp-contract=off, never -ffast-math: the compiler must not re-fuse or reorder.
 */
#include <math.h>
#include <string.h>

#include "nc_policy.h"
#include "nc_model.h"

#if NC_MODEL_VARIANT_INT8
#error "nc_policy_float.c needs a float export (netcatch export --variant float)"
#endif

static float nc_activation_a[NC_MODEL_MAX_WIDTH];
static float nc_activation_b[NC_MODEL_MAX_WIDTH];

#define NC_FLT_MIN 0x1p-126f

/* Exact below FLT_MIN (inputs, and sums of two floats, which are exact there). */
static float nc_flush_denormal(float x)
{
    return fabsf(x) < NC_FLT_MIN ? copysignf(0.0f, x) : x;
}

/* fmaf(a, b, c) as x86 computes it under flush-to-zero: a result is tiny, and becomes a zero of its sign, when
 * it rounds below FLT_MIN at full precision (x86 detects tininess after rounding). Gradual underflow rounds
 * the exact values in [FLT_MIN - 2^-150, FLT_MIN - 2^-151) up to FLT_MIN instead; for those the same fmaf
 * 2^24 higher (exact scaling: such operands are far from overflow, and an overflow compares false) decides.
 * r = fmaf(a, b, c) is at most FLT_MIN in magnitude, or NaN (kept). */
static float nc_flush_fma_result(float a, float b, float c, float r)
{
    if (r != r || (fabsf(r) == NC_FLT_MIN && !(fabsf(fmaf(a * 0x1p24f, b, c * 0x1p24f)) < 0x1p-102f))) return r;
    return copysignf(0.0f, r);
}

static inline float nc_fma_ftz(float a, float b, float c)
{
    float r = fmaf(a, b, c);
    return fabsf(r) > NC_FLT_MIN ? r : nc_flush_fma_result(a, b, c, r);
}

static float nc_bits_to_float(uint32_t bits)
{
    float f;
    memcpy(&f, &bits, sizeof f);
    return f;
}

/* XLA:CPU's tanh (its LLVM IR, with the multiply-adds the backend fuses into FMA). */
static float nc_tanh_xla(float x)
{
    static const uint32_t numerator[7] = {0xA59F25C0u, 0x2A61337Eu, 0xAEBD37FFu, 0x335C0041u,
                                          0x3779434Au, 0x3A270DEDu, 0x3BA059DCu};
    static const uint32_t denominator[4] = {0x35A0D3D8u, 0x38F895D6u, 0x3B14AA05u, 0x3BA059DDu};
    const float clamp = nc_bits_to_float(0x40FFF644u); /* 7.99881172 */
    float ax = fabsf(x);
    float xc = x < -clamp ? -clamp : x;
    xc = xc > clamp ? clamp : xc;
    float x2 = xc * xc;
    float p = fmaf(x2, nc_bits_to_float(numerator[0]), nc_bits_to_float(numerator[1]));
    for (int i = 2; i < 7; i++) p = fmaf(x2, p, nc_bits_to_float(numerator[i]));
    p = xc * p;
    float q = fmaf(x2, nc_bits_to_float(denominator[0]), nc_bits_to_float(denominator[1]));
    for (int i = 2; i < 4; i++) q = fmaf(x2, q, nc_bits_to_float(denominator[i]));
    float r = p / q;
    if (ax < 4.0e-4f) r = x;
    if (ax >= 20.0f) r = copysignf(1.0f, x);
    return r;
}

static float nc_finish(const nc_dense_f32 *layer, float acc, uint16_t o)
{
    acc = nc_flush_denormal(acc + layer->bias[o]);
    return layer->relu ? (acc > 0.0f ? acc : 0.0f) : acc;
}

/* One output's dot product, every partial sum flushed (nc_fma_ftz). */
static float nc_dot_ftz(const nc_dense_f32 *layer, const float *in, uint16_t o)
{
    const float *w = layer->weights + (size_t)o * layer->n_in;
    float acc = 0.0f;
    for (uint16_t k = 0; k < layer->n_in; k++) acc = nc_fma_ftz(in[k], w[k], acc);
    return acc;
}

/* Whether no partial sum of the layer can reach (0, FLT_MIN], where flushing would matter: every nonzero input at
 * least min_safe_input in magnitude (nc_policy.h). Inputs are flushed, normal or zero; NaN and inf compare safe. */
static int nc_sums_stay_normal(const nc_dense_f32 *layer, const float *in)
{
    int tiny = 0;
    for (uint16_t k = 0; k < layer->n_in; k++) tiny |= (in[k] != 0.0f) & (fabsf(in[k]) < layer->min_safe_input);
    return !tiny;
}

/* Outputs in blocks of NC_DENSE_BLOCK independent accumulators, unrolled so that they stay in registers
 * (instruction-level parallelism instead of one serial fmaf chain); each output still sums k = 0, 1, ... in
 * order, so the result is unchanged. Plain fmaf there equals the flushed sum, as no partial sum can be tiny;
 * otherwise (tiny inputs only) and for the outputs after the last block, each output sums with the flushes. */
#define NC_DENSE_BLOCK 8

static void nc_dense(const nc_dense_f32 *layer, const float *in, float *out)
{
    const uint16_t n_in = layer->n_in, n_out = layer->n_out;
    uint16_t o = 0;
    if (nc_sums_stay_normal(layer, in))
        for (; o + NC_DENSE_BLOCK <= n_out; o += NC_DENSE_BLOCK) {
            float acc[NC_DENSE_BLOCK] = {0.0f};
            const float *w = layer->weights + (size_t)o * n_in;
            for (uint16_t k = 0; k < n_in; k++)
#pragma GCC unroll 8
                for (int j = 0; j < NC_DENSE_BLOCK; j++) acc[j] = fmaf(in[k], w[(size_t)j * n_in + k], acc[j]);
            for (int j = 0; j < NC_DENSE_BLOCK; j++) out[o + j] = nc_finish(layer, acc[j], (uint16_t)(o + j));
        }
    for (; o < n_out; o++) out[o] = nc_finish(layer, nc_dot_ftz(layer, in, o), o);
}

void nc_policy_command(const float obs[NC_OBS_SIZE], float command[NC_CMD_SIZE])
{
    float *in = nc_activation_a, *out = nc_activation_b;
    for (int k = 0; k < NC_OBS_SIZE; k++) in[k] = nc_flush_denormal(obs[k]);
    for (int l = 0; l < NC_MODEL_N_LAYERS; l++) {
        nc_dense(&nc_model_layers[l], in, out);
        float *t = in;
        in = out;
        out = t;
    }
    for (int j = 0; j < NC_CMD_SIZE; j++) {
        /* A NaN mean (only from huge finite or non-finite inputs: inf - inf in the sums, where jax.jit's output
         * is NaN too) acts as a zero mean, the box's centre: the kernel never writes NaN. */
        float a = in[j] == in[j] ? nc_tanh_xla(in[j]) : 0.0f;
        float c = fmaf(0.5f * (a + 1.0f), nc_model_command_span[j], nc_model_command_low[j]);
        c = c < nc_model_command_low[j] ? nc_model_command_low[j] : c;
        command[j] = c > nc_model_command_high[j] ? nc_model_command_high[j] : c;
    }
}

/* Whether every layer descriptor's scalars equal their checksummed copy (nc_model_layer_shape and
 * nc_model_layer_min_safe_input, in the CRC): a flipped width would otherwise send the kernel past its buffers. */
static int nc_layers_intact(void)
{
    for (int l = 0; l < NC_MODEL_N_LAYERS; l++) {
        const nc_dense_f32 *layer = &nc_model_layers[l];
        if (layer->n_in != nc_model_layer_shape[l][0] || layer->n_out != nc_model_layer_shape[l][1]
            || layer->relu != nc_model_layer_shape[l][2]
            || layer->min_safe_input != nc_model_layer_min_safe_input[l])
            return 0;
    }
    return 1;
}

nc_selftest_result nc_policy_selftest(uint32_t max_ulp, uint32_t *worst_ulp)
{
    uint32_t crc = nc_crc32_blobs(nc_model_blobs, sizeof nc_model_blobs / sizeof nc_model_blobs[0]);
    uint32_t worst = 0;
    if (worst_ulp) *worst_ulp = 0;
    /* The tables and descriptors first: the vectors run only through a model known to be intact. */
    if (crc != NC_MODEL_CRC32 || !nc_layers_intact()) return NC_SELFTEST_CRC_MISMATCH;
    for (int v = 0; v < NC_MODEL_SELFTEST_N; v++) {
        float command[NC_CMD_SIZE];
        nc_policy_command(nc_model_selftest_obs[v], command);
        for (int j = 0; j < NC_CMD_SIZE; j++) {
            uint32_t d = nc_float_ulp_distance(command[j], nc_model_selftest_command[v][j]);
            worst = d > worst ? d : worst;
        }
    }
    if (worst_ulp) *worst_ulp = worst;
    return worst > max_ulp ? NC_SELFTEST_VECTOR_MISMATCH : NC_SELFTEST_OK;
}

const char *nc_policy_fingerprint(void) { return NC_MODEL_FINGERPRINT; }
const char *nc_policy_variant(void) { return "float"; }
