/* The int8 dense layer for x86-64 with AVX2, included by nc_policy_int8.c (after nc_model.h) where __AVX2__ is
 * defined: the host build's -march=native on a CPU that has it, so the choice is made at build time (a CPU
 * without AVX2 builds the reference layer). The centred inputs are int16 once per layer; _mm256_madd_epi16
 * multiplies sixteen of them by a row's weights, sign-extended from int8, and adds neighbouring products into
 * eight int32 partial sums. Eight rows' partial sums reduce together (horizontal adds) to eight outputs, which are
 * requantised together where every shift of them exceeds 32 (nc_int8_finish_fast's steps). The int32 sums are the
 * reference's (integers are exact in any order; the vector adds wrap as int32 addition does).
 */
#ifndef NC_POLICY_INT8_AVX2_H
#define NC_POLICY_INT8_AVX2_H

#include <immintrin.h>

#include "nc_policy_int8.h"

#if !NC_INT8_KERNEL_AVX2
#error "nc_policy_int8_avx2.h needs AVX2 (__AVX2__)"
#endif

#define NC_AVX2_ROWS 8
#define NC_AVX2_LANES 16 /* int16 inputs per madd */
/* The centred inputs with room up to a whole number of lanes: a half chunk reads 8 inputs past its own, which
 * meet zero weights. */
#define NC_AVX2_PADDED ((NC_MODEL_MAX_WIDTH + NC_AVX2_LANES - 1) / NC_AVX2_LANES * NC_AVX2_LANES)

/* Eight int32 partial sums of row . x over the first n_vector inputs (a multiple of 8): whole 16-input chunks,
 * then one half chunk whose weights are loaded as 8 bytes (zero above, so x's next 8 lanes do not count). */
static inline __m256i nc_row_partial(const int8_t *row, const int16_t *x, uint16_t n_vector)
{
    __m256i sum = _mm256_setzero_si256();
    uint16_t k = 0;
    for (; k + NC_AVX2_LANES <= n_vector; k += NC_AVX2_LANES) {
        const __m256i w = _mm256_cvtepi8_epi16(_mm_loadu_si128((const __m128i *)(const void *)(row + k)));
        sum = _mm256_add_epi32(sum, _mm256_madd_epi16(w, _mm256_loadu_si256((const __m256i *)(const void *)(x + k))));
    }
    if (k < n_vector) {
        const __m256i w = _mm256_cvtepi8_epi16(_mm_loadl_epi64((const __m128i *)(const void *)(row + k)));
        sum = _mm256_add_epi32(sum, _mm256_madd_epi16(w, _mm256_loadu_si256((const __m256i *)(const void *)(x + k))));
    }
    return sum;
}

/* The total of each of eight vectors, in order. */
static inline __m256i nc_totals8(const __m256i s[NC_AVX2_ROWS])
{
    const __m256i a = _mm256_hadd_epi32(_mm256_hadd_epi32(s[0], s[1]), _mm256_hadd_epi32(s[2], s[3]));
    const __m256i b = _mm256_hadd_epi32(_mm256_hadd_epi32(s[4], s[5]), _mm256_hadd_epi32(s[6], s[7]));
    /* a = rows 0-3 of the low 128 bits | rows 0-3 of the high 128 bits; b likewise for rows 4-7 */
    return _mm256_add_epi32(_mm256_permute2x128_si256(a, b, 0x20), _mm256_permute2x128_si256(a, b, 0x31));
}

#define NC_AVX2_LOAD(p) _mm256_loadu_si256((const __m256i *)(const void *)(p))

/* nc_int8_finish_fast of eight outputs from o at once, every shift of them above 32 (nc_shifts_above32): the high
 * words of the 64-bit products acc * M0 (even lanes, then the odd ones), then the same 32-bit steps. */
static inline __m256i nc_finish8(const nc_dense_i8 *layer, __m256i acc, uint16_t o, int last)
{
    const __m256i m0 = NC_AVX2_LOAD(layer->m0 + o), one = _mm256_set1_epi32(1);
    const __m256i even = _mm256_mul_epi32(acc, m0);
    const __m256i odd = _mm256_mul_epi32(_mm256_srli_epi64(acc, 32), _mm256_srli_epi64(m0, 32));
    const __m256i high = _mm256_blend_epi32(_mm256_srli_epi64(even, 32), odd, 0xAA);
    const __m256i shift = _mm256_sub_epi32(NC_AVX2_LOAD(layer->shift + o), _mm256_set1_epi32(32));
    const __m256i y = _mm256_srav_epi32(_mm256_add_epi32(high, _mm256_sllv_epi32(one, _mm256_sub_epi32(shift, one))),
                                        shift);
    if (last) return y;
    const __m256i zero = _mm256_set1_epi32(layer->output_zero);
    return _mm256_min_epi32(_mm256_max_epi32(_mm256_add_epi32(y, zero), zero), _mm256_set1_epi32(127));
}

static inline int nc_shifts_above32(const nc_dense_i8 *layer, uint16_t o)
{
    return _mm256_movemask_epi8(_mm256_cmpgt_epi32(NC_AVX2_LOAD(layer->shift + o), _mm256_set1_epi32(32))) == -1;
}

static void nc_int8_dense_avx2(const nc_dense_i8 *layer, const int32_t *in, int32_t *out, int last)
{
    static int16_t centred[NC_AVX2_PADDED];
    const uint16_t n_in = layer->n_in, n_out = layer->n_out, n_vector = (uint16_t)(n_in & ~7u);
    for (uint16_t k = 0; k < n_in; k++) centred[k] = (int16_t)(in[k] - layer->input_zero);
    for (uint16_t o = 0; o < n_out; o += NC_AVX2_ROWS) {
        /* A last block of fewer rows repeats its last row and keeps only the rows it has. */
        const int8_t *row[NC_AVX2_ROWS];
        __m256i partial[NC_AVX2_ROWS];
        for (int j = 0; j < NC_AVX2_ROWS; j++) {
            row[j] = layer->weights + (size_t)(o + j < n_out ? o + j : n_out - 1) * n_in;
            partial[j] = nc_row_partial(row[j], centred, n_vector);
        }
        const __m256i totals = nc_totals8(partial);
        if (o + NC_AVX2_ROWS <= n_out && n_vector == n_in && nc_shifts_above32(layer, o)) {
            const __m256i acc = _mm256_add_epi32(totals, NC_AVX2_LOAD(layer->bias + o));
            _mm256_storeu_si256((__m256i *)(void *)(out + o), nc_finish8(layer, acc, o, last));
            continue;
        }
        int32_t acc[NC_AVX2_ROWS];
        _mm256_storeu_si256((__m256i *)(void *)acc, totals);
        for (int j = 0; j < NC_AVX2_ROWS && o + j < n_out; j++) {
            acc[j] += layer->bias[o + j];
            for (uint16_t k = n_vector; k < n_in; k++) acc[j] += (int32_t)row[j][k] * centred[k];
            out[o + j] = nc_int8_finish_fast(layer, acc[j], (uint16_t)(o + j), last);
        }
    }
}
#endif
