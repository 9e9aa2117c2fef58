/* Integer-only reference kernel: int8 weights and activations, int32 accumulators, single-rounding
 * requantisation, Q15 tanh table, Q16 action mapping (export/fixed_point.py is its twin, bit for bit). The
 * dense layer is the portable reference below or, chosen at build time, the target's optimised one
 * (nc_policy_int8.h), which gives the same integers.
 * No float instruction on the inference path (nc_policy_command_q16); nc_policy_command converts at the
 * edges for float callers.
 */
#include "nc_policy_int8.h"
#include "nc_model.h"

#if !NC_MODEL_VARIANT_INT8
#error "nc_policy_int8.c needs an int8 export (netcatch export --variant int8)"
#endif

static int32_t nc_activation_a[NC_MODEL_MAX_WIDTH];
static int32_t nc_activation_b[NC_MODEL_MAX_WIDTH];

#if NC_INT8_KERNEL_ARM_DSP
#include "nc_policy_int8_arm_dsp.h"
#elif NC_INT8_KERNEL_AVX2
#include "nc_policy_int8_avx2.h"
#else
/* The reference layer. As in the float kernel: blocks of independent accumulators, each output summed in order
 * (integers are exact in any order anyway; the blocking is for speed). The input is centred on its zero point
 * once. */
#define NC_DENSE_BLOCK 8

static void nc_int8_dense_reference(const nc_dense_i8 *layer, const int32_t *in, int32_t *out, int last)
{
    static int16_t centred[NC_MODEL_MAX_WIDTH];
    const uint16_t n_in = layer->n_in, n_out = layer->n_out;
    for (uint16_t k = 0; k < n_in; k++) centred[k] = (int16_t)(in[k] - layer->input_zero);
    uint16_t o = 0;
    for (; o + NC_DENSE_BLOCK <= n_out; o += NC_DENSE_BLOCK) {
        int32_t acc[NC_DENSE_BLOCK];
        for (int j = 0; j < NC_DENSE_BLOCK; j++) acc[j] = layer->bias[o + j];
        const int8_t *w = layer->weights + (size_t)o * n_in;
        for (uint16_t k = 0; k < n_in; k++)
            for (int j = 0; j < NC_DENSE_BLOCK; j++) acc[j] += (int32_t)w[(size_t)j * n_in + k] * centred[k];
        for (int j = 0; j < NC_DENSE_BLOCK; j++)
            out[o + j] = nc_int8_finish(layer, acc[j], (uint16_t)(o + j), last);
    }
    for (; o < n_out; o++) {
        const int8_t *w = layer->weights + (size_t)o * n_in;
        int32_t acc = layer->bias[o];
        for (uint16_t k = 0; k < n_in; k++) acc += (int32_t)w[k] * centred[k];
        out[o] = nc_int8_finish(layer, acc, o, last);
    }
}
#endif

/* Q12 -> Q15 by linear interpolation in the 257-entry table over [0, 8]; odd symmetry. 32-bit throughout (the
 * M4 and M3 have no 64-bit ALU): the magnitude is clamped to the table's 2^15 Q12 units before any product, so
 * (hi - lo) * frac stays below 2^15 * 2^7. */
static int32_t nc_tanh_q15(int32_t pre_q12)
{
    const int step_bits = 7; /* Q12 units per table step (1/32) */
    const uint32_t top = (uint32_t)(NC_MODEL_TANH_TABLE_SIZE - 1) << step_bits;
    uint32_t mag = pre_q12 < 0 ? 0u - (uint32_t)pre_q12 : (uint32_t)pre_q12; /* exact for INT32_MIN too */
    mag = mag > top ? top : mag;
    uint32_t idx = mag >> step_bits;
    if (idx > NC_MODEL_TANH_TABLE_SIZE - 2) idx = NC_MODEL_TANH_TABLE_SIZE - 2;
    const int32_t frac = (int32_t)(mag - (idx << step_bits));
    const int32_t lo = nc_model_tanh_q15[idx], hi = nc_model_tanh_q15[idx + 1];
    const int32_t y = lo + (((hi - lo) * frac + (1 << (step_bits - 1))) >> step_bits); /* >= 0 here */
    return pre_q12 < 0 ? -y : y;
}

void nc_policy_command_q16(const int32_t obs_q16[NC_OBS_SIZE], int32_t command_q16[NC_CMD_SIZE])
{
    int32_t *in = nc_activation_a, *out = nc_activation_b;
    for (int k = 0; k < NC_OBS_SIZE; k++)
        in[k] = nc_int8_input(obs_q16[k], nc_model_input_m0[k], nc_model_input_shift[k]);
    for (int l = 0; l < NC_MODEL_N_LAYERS; l++) {
        NC_INT8_DENSE(&nc_model_layers[l], in, out, l == NC_MODEL_N_LAYERS - 1);
        int32_t *t = in;
        in = out;
        out = t;
    }
    for (int j = 0; j < NC_CMD_SIZE; j++) {
        int64_t a = nc_tanh_q15(in[j]);
        int64_t c = nc_model_command_low_q16[j]
                    + nc_shift_right_floor((a + (1 << 15)) * nc_model_command_span_q16[j] + (1 << 15), 16);
        command_q16[j] = (int32_t)nc_clamp64(c, nc_model_command_low_q16[j], nc_model_command_high_q16[j]);
    }
}

void nc_policy_command(const float obs[NC_OBS_SIZE], float command[NC_CMD_SIZE])
{
    int32_t obs_q16[NC_OBS_SIZE], command_q16[NC_CMD_SIZE];
    for (int k = 0; k < NC_OBS_SIZE; k++) obs_q16[k] = nc_q16_from_float(obs[k]);
    nc_policy_command_q16(obs_q16, command_q16);
    for (int j = 0; j < NC_CMD_SIZE; j++) command[j] = (float)command_q16[j] / 65536.0f;
}

/* Whether every layer descriptor's scalars equal their checksummed copy (nc_model_layer_shape and
 * nc_model_layer_zero, in the CRC): a flipped width would otherwise send the kernel past its buffers. */
static int nc_layers_intact(void)
{
    for (int l = 0; l < NC_MODEL_N_LAYERS; l++) {
        const nc_dense_i8 *layer = &nc_model_layers[l];
        if (layer->n_in != nc_model_layer_shape[l][0] || layer->n_out != nc_model_layer_shape[l][1]
            || layer->relu != nc_model_layer_shape[l][2] || layer->input_zero != nc_model_layer_zero[l][0]
            || layer->output_zero != nc_model_layer_zero[l][1])
            return 0;
    }
    return 1;
}

nc_selftest_result nc_policy_selftest(uint32_t max_ulp, uint32_t *worst_ulp)
{
    (void)max_ulp; /* integers: always exact */
    uint32_t crc = nc_crc32_blobs(nc_model_blobs, sizeof nc_model_blobs / sizeof nc_model_blobs[0]);
    uint32_t mismatches = 0;
    if (worst_ulp) *worst_ulp = 0;
    /* The tables and descriptors first: the vectors run only through a model known to be intact. */
    if (crc != NC_MODEL_CRC32 || !nc_layers_intact()) return NC_SELFTEST_CRC_MISMATCH;
    for (int v = 0; v < NC_MODEL_SELFTEST_N; v++) {
        int32_t command_q16[NC_CMD_SIZE];
        nc_policy_command_q16(nc_model_selftest_obs_q16[v], command_q16);
        for (int j = 0; j < NC_CMD_SIZE; j++) mismatches += command_q16[j] != nc_model_selftest_command_q16[v][j];
    }
    if (worst_ulp) *worst_ulp = mismatches;
    return mismatches ? NC_SELFTEST_VECTOR_MISMATCH : NC_SELFTEST_OK;
}

const char *nc_policy_fingerprint(void) { return NC_MODEL_FINGERPRINT; }
const char *nc_policy_variant(void) { return "int8"; }
const char *nc_policy_kernel(void) { return NC_INT8_KERNEL; }
