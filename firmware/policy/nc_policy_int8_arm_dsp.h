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
#include <string.h>

#include "nc_policy_int8.h"

#if !NC_INT8_KERNEL_ARM_DSP
#error "nc_policy_int8_arm_dsp.h needs the DSP extension (__ARM_FEATURE_DSP)"
#endif

static inline int16x2_t nc_pair(int32_t low, int32_t high)
{
    return (int16x2_t)((uint32_t)(uint16_t)low | (uint32_t)(uint16_t)high << 16);
}

/* acc + w0 x0 + w1 x1 + w2 x2 + w3 x3 for the four weights at w and the pairs (x0, x2), (x1, x3). */
static inline int32_t nc_smlad4(const int8_t *w, int16x2_t x02, int16x2_t x13, int32_t acc)
{
    uint32_t word;
    memcpy(&word, w, sizeof word); /* one LDR: the M4 and M7 load unaligned words */
    int16x2_t w13; /* SXTB16's own rotation: GCC 12's ACLE has no rotated form and does not fold a ROR into it */
    __asm__("sxtb16 %0, %1, ror #8" : "=r"(w13) : "r"(word));
    acc = __smlad(__sxtb16((int8x4_t)word), x02, acc);
    return __smlad(w13, x13, acc);
}

/* The sums of four consecutive rows (w + j stride) over the packed inputs; rows 1 and 3 are addressed from
 * rows 0 and 2, one live pointer fewer for a loop that needs nearly every register. */
static void nc_dot4(const int8_t *w, size_t stride, const int16x2_t *x, const int16x2_t *x_end, int32_t sum[4])
{
    const int8_t *w2 = w + 2 * stride;
    int32_t s0 = 0, s1 = 0, s2 = 0, s3 = 0;
    for (; x < x_end; x += 2, w += 4, w2 += 4) {
        const int16x2_t x02 = x[0], x13 = x[1];
        s0 = nc_smlad4(w, x02, x13, s0);
        s1 = nc_smlad4(w + stride, x02, x13, s1);
        s2 = nc_smlad4(w2, x02, x13, s2);
        s3 = nc_smlad4(w2 + stride, x02, x13, s3);
    }
    sum[0] = s0, sum[1] = s1, sum[2] = s2, sum[3] = s3;
}

/* row . (in - zero) over the inputs [from, to): the columns past the packed ones, the rows past the blocks. */
static int32_t nc_dot_scalar(const int8_t *row, const int32_t *in, int32_t zero, unsigned from, unsigned to)
{
    int32_t sum = 0;
    for (unsigned k = from; k < to; k++) sum += (int32_t)row[k] * (in[k] - zero);
    return sum;
}

static void nc_int8_dense_arm_dsp(const nc_dense_i8 *layer, const int32_t *in, int32_t *out, int last)
{
    static int16x2_t pairs[NC_MODEL_MAX_WIDTH / 2];
    const unsigned n_in = layer->n_in, n_out = layer->n_out, n_in4 = n_in & ~3u;
    const int32_t zero = layer->input_zero;
    for (unsigned k = 0; k < n_in4; k += 4) {
        pairs[k / 2] = nc_pair(in[k] - zero, in[k + 2] - zero);
        pairs[k / 2 + 1] = nc_pair(in[k + 1] - zero, in[k + 3] - zero);
    }
    unsigned o = 0;
    for (; o + 4 <= n_out; o += 4) {
        int32_t sum[4];
        nc_dot4(layer->weights + (size_t)o * n_in, n_in, pairs, pairs + n_in4 / 2, sum);
        for (unsigned j = 0; j < 4; j++) {
            const int8_t *row = layer->weights + (size_t)(o + j) * n_in;
            const int32_t acc = layer->bias[o + j] + sum[j] + nc_dot_scalar(row, in, zero, n_in4, n_in);
            out[o + j] = nc_int8_finish_fast(layer, acc, (uint16_t)(o + j), last);
        }
    }
    for (; o < n_out; o++) {
        const int32_t acc = layer->bias[o] + nc_dot_scalar(layer->weights + (size_t)o * n_in, in, zero, 0, n_in);
        out[o] = nc_int8_finish_fast(layer, acc, (uint16_t)o, last);
    }
}
#endif
