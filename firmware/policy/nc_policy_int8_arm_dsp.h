/* The int8 dense layer for Cortex-M4/M7 with the DSP extension, included by nc_policy_int8.c (after nc_model.h)
 * where __ARM_FEATURE_DSP is defined. SMLAD multiplies two pairs of int16 and adds both products to an
 * accumulator. One 32-bit load holds four int8 weights w0..w3 of a row; SXTB16 sign-extends bytes 0 and 2 into
 * the pair (w0, w2), and of the word rotated by 8 bits bytes 1 and 3 into (w1, w3). So the centred inputs are
 * packed once per layer in that order, (x0, x2) then (x1, x3), and the weights keep the export's row-major order
 * (no export option, the same header and goldens). Four rows at a time share each input pair. The int32 sums are
 * the reference's (integers are exact in any order; SMLAD wraps as int32 addition does).
 */
#ifndef NC_POLICY_INT8_ARM_DSP_H
#define NC_POLICY_INT8_ARM_DSP_H

#include <arm_acle.h>

#include "nc_policy_int8.h"

#if !NC_INT8_KERNEL_ARM_DSP
#error "nc_policy_int8_arm_dsp.h needs the DSP extension (__ARM_FEATURE_DSP)"
#endif

static inline int16x2_t nc_pair(int32_t low, int32_t high)
{
    return (int16x2_t)(((uint32_t)low & 0xFFFFu) | (uint32_t)high << 16); /* PKHBT */
}

/* out[j] = bias[j] + row j . (the n_pairs packed input pairs at x) for four consecutive rows (w + j stride). The
 * loop is assembly: GCC 12 spills its thirteen live values and cannot fold a rotation into SXTB16 (no ACLE form).
 * Per four inputs of the four rows: one LDRD of the two pairs, four LDRs of weight words (rows 1 and 3 at rows 0
 * and 2 plus the stride; the M4 and M7 load unaligned words), eight SXTB16, eight SMLAD: 16 multiply-accumulates
 * in 21 instructions, and a compare and a branch per sixteen inputs (per eight where their number is no multiple
 * of 16). Not inlined: the loop takes nearly every register, and the call saves the caller's with one push and
 * one pop (inlined, GCC spilled them one by one every block). */
__attribute__((noinline)) static void nc_block4(const int8_t *w, size_t stride, const int16x2_t *x,
                                                unsigned n_pairs, const int32_t *bias, int32_t *out)
{
    const int8_t *w2 = w + 2 * stride;
    const int16x2_t *const x_end = x + n_pairs;
    int32_t s0 = bias[0], s1 = bias[1], s2 = bias[2], s3 = bias[3], x02, x13, word, half;
#define NC_ROW(acc, address)                       \
    "ldr    %[word], " address "\n\t"              \
    "sxtb16 %[half], %[word]\n\t"                  \
    "smlad  " acc ", %[half], %[x02], " acc "\n\t" \
    "sxtb16 %[word], %[word], ror #8\n\t"          \
    "smlad  " acc ", %[word], %[x13], " acc "\n\t"
#define NC_FOUR_INPUTS                                                                        \
    "ldrd   %[x02], %[x13], [%[x]], #8\n\t"                                                   \
    NC_ROW("%[s1]", "[%[w], %[stride]]") NC_ROW("%[s0]", "[%[w]], #4")                        \
    NC_ROW("%[s3]", "[%[w2], %[stride]]") NC_ROW("%[s2]", "[%[w2]], #4")
#define NC_OPERANDS                                                                                           \
    : [s0] "+r"(s0), [s1] "+r"(s1), [s2] "+r"(s2), [s3] "+r"(s3), [w] "+r"(w), [w2] "+r"(w2), [x] "+r"(x),   \
      [x02] "=&r"(x02), [x13] "=&r"(x13), [word] "=&r"(word), [half] "=&r"(half)                               \
    : [stride] "r"(stride), [x_end] "r"(x_end)                                                                 \
    : "cc", "memory"
    if (n_pairs && (n_pairs & 6) == 0) { /* sixteen inputs a turn */
        __asm__("1:\n\t" NC_FOUR_INPUTS NC_FOUR_INPUTS NC_FOUR_INPUTS NC_FOUR_INPUTS "cmp    %[x], %[x_end]\n\t"
                "bne    1b" NC_OPERANDS);
    } else {
        if (n_pairs & 2) /* an odd group of four inputs first */
            __asm__(NC_FOUR_INPUTS NC_OPERANDS);
        if (x != x_end)
            __asm__("1:\n\t" NC_FOUR_INPUTS NC_FOUR_INPUTS "cmp    %[x], %[x_end]\n\t"
                    "bne    1b" NC_OPERANDS);
    }
#undef NC_OPERANDS
#undef NC_FOUR_INPUTS
#undef NC_ROW
    out[0] = s0, out[1] = s1, out[2] = s2, out[3] = s3;
}

/* row . (in - zero) over the inputs [from, to). */
static int32_t nc_dot_scalar(const int8_t *row, const int32_t *in, int32_t zero, unsigned from, unsigned to)
{
    int32_t sum = 0;
    for (unsigned k = from; k < to; k++) sum += (int32_t)row[k] * (in[k] - zero);
    return sum;
}

/* nc_int8_finish of a hidden layer whose output zero point is -128: where the shift exceeds 32, the steps of
 * nc_requantise_above32 with the zero point taken in as 2 (-128) before the last halving (which SSAT's operand
 * shift then does) and SSAT's clamp to [-128, 127]. */
static inline int32_t nc_finish_relu_floor_128(const nc_dense_i8 *layer, int32_t acc, uint16_t o)
{
    const int32_t shift = layer->shift[o];
    if (shift <= 32) return nc_int8_finish(layer, acc, o, 0);
    const int32_t high = (int32_t)nc_shift_right_floor((int64_t)acc * layer->m0[o], 32);
    return __ssat(nc_shift_right_floor32(nc_shift_right_floor32(high, shift - 33) + 1 - 2 * 128, 1), 8);
}

static void nc_int8_dense_arm_dsp(const nc_dense_i8 *layer, const int32_t *in, int32_t *out, int last)
{
    static int16x2_t pairs[NC_MODEL_MAX_WIDTH / 2];
    const unsigned n_in = layer->n_in, n_out = layer->n_out, n_in4 = n_in & ~3u;
    const int32_t zero = layer->input_zero;
    const int16x2_t zeros = nc_pair(zero, zero);
    int16x2_t *pair = pairs; /* pointers, not indices: two instructions fewer per four inputs */
    for (const int32_t *x = in, *const x_end = in + n_in4; x != x_end; x += 4, pair += 2) {
        pair[0] = __ssub16(nc_pair(x[0], x[2]), zeros); /* both halves centred at once: |in - zero| <= 255 */
        pair[1] = __ssub16(nc_pair(x[1], x[3]), zeros);
    }
    /* The accumulators first (out holds them), then their requantisation in a loop of its own: each loop then has
     * the registers it needs. */
    const unsigned blocked = n_out & ~3u; /* rows in blocks of four */
    for (unsigned o = 0; o < blocked; o += 4)
        nc_block4(layer->weights + (size_t)o * n_in, n_in, pairs, n_in4 / 2, layer->bias + o, out + o);
    if (n_in4 < n_in) /* the columns past the packed ones */
        for (unsigned o = 0; o < blocked; o++)
            out[o] += nc_dot_scalar(layer->weights + (size_t)o * n_in, in, zero, n_in4, n_in);
    for (unsigned o = blocked; o < n_out; o++) /* the rows past the blocks */
        out[o] = layer->bias[o] + nc_dot_scalar(layer->weights + (size_t)o * n_in, in, zero, 0, n_in);
    if (!last && layer->output_zero == -128) /* the scheme's ReLU floor (fixed_point.quantise): SSAT clamps to it */
        for (unsigned o = 0; o < n_out; o++) out[o] = nc_finish_relu_floor_128(layer, out[o], (uint16_t)o);
    else
        for (unsigned o = 0; o < n_out; o++) out[o] = nc_int8_finish_fast(layer, out[o], (uint16_t)o, last);
}
#endif
