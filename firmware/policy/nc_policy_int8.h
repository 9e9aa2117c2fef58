/* The int8 kernel's dense layer, chosen at build time from the compiler's target macros, and the requantisation
 * every layer shares. nc_policy_int8.c holds the portable reference layer and includes the optimised one of the
 * target beside it (one translation unit: its symbols stay nc_policy_int8.c's):
 *   nc_policy_int8_arm_dsp.h  Cortex-M4/M7 with the DSP extension (__ARM_FEATURE_DSP): SMLAD
 *   nc_policy_int8_avx2.h     x86-64 with AVX2 (__AVX2__, e.g. the host build's -march=native): _mm256_madd_epi16
 * -DNC_KERNEL_REFERENCE builds the reference layer everywhere. Integer sums are exact in any order, so every
 * layer gives the reference's outputs bit for bit (tests/test_export.py).
 */
#ifndef NC_POLICY_INT8_H
#define NC_POLICY_INT8_H

#include "nc_policy.h"

#if !defined(NC_KERNEL_REFERENCE) && defined(__ARM_FEATURE_DSP)
#define NC_INT8_KERNEL_ARM_DSP 1
#define NC_INT8_KERNEL "arm-dsp"
#define NC_INT8_DENSE nc_int8_dense_arm_dsp
#elif !defined(NC_KERNEL_REFERENCE) && defined(__AVX2__) && defined(__x86_64__)
#define NC_INT8_KERNEL_AVX2 1
#define NC_INT8_KERNEL "avx2"
#define NC_INT8_DENSE nc_int8_dense_avx2
#else
#define NC_INT8_KERNEL_REFERENCE 1
#define NC_INT8_KERNEL "reference"
#define NC_INT8_DENSE nc_int8_dense_reference
#endif

/* The dense layer this build runs, for logs and tests: "reference", "arm-dsp" or "avx2". */
const char *nc_policy_kernel(void);

/* (acc * M0 + 2^(shift - 1)) >> shift: one rounding (half up), 64-bit. */
static inline int64_t nc_requantise(int64_t acc, int32_t m0, int32_t shift)
{
    return nc_shift_right_floor(acc * (int64_t)m0 + ((int64_t)1 << (shift - 1)), shift);
}

static inline int64_t nc_clamp64(int64_t v, int64_t lo, int64_t hi) { return v < lo ? lo : (v > hi ? hi : v); }

/* An output's accumulator -> its activation (hidden layer) or its Q12 pre-activation (the mean head). */
static inline int32_t nc_int8_finish(const nc_dense_i8 *layer, int32_t acc, uint16_t o, int last)
{
    int64_t y = nc_requantise(acc, layer->m0[o], layer->shift[o]);
    return last ? (int32_t)nc_clamp64(y, -((int64_t)1 << 30), (int64_t)1 << 30)
                : (int32_t)nc_clamp64(y + layer->output_zero, layer->output_zero, 127);
}

/* nc_shift_right_floor in 32 bits. */
static inline int32_t nc_shift_right_floor32(int32_t v, int s)
{
    return v >= 0 ? (v >> s) : -(((-(v + 1)) >> s) + 1);
}

/* nc_requantise(acc, m0, shift) for shift > 32 in 32-bit steps, for the optimised builds. With P = acc * M0 =
 * H 2^32 + L (0 <= L < 2^32) and d = 2^(shift - 32) >= 2: floor((P + 2^(shift - 1)) / 2^shift)
 * = floor((H + d / 2 + L / 2^32) / d) = floor((H + d / 2) / d), because L / 2^32 < 1 cannot carry an integer over a
 * multiple of d; and that is floor((floor(H / (d / 2)) + 1) / 2), the remainder of H below d / 2 adding less than a
 * half. |H| <= 2^30: all of it fits in 32 bits. */
static inline int32_t nc_requantise_above32(int32_t acc, int32_t m0, int32_t shift)
{
    const int32_t high = (int32_t)nc_shift_right_floor((int64_t)acc * m0, 32);
    return nc_shift_right_floor32(nc_shift_right_floor32(high, shift - 33) + 1, 1);
}

/* clamp(nc_requantise(acc, m0, shift), lo, hi), through nc_requantise_above32 where the shift exceeds 32 (every
 * hidden layer and the observation of the shipped exports). */
static inline int32_t nc_requantise_clamp(int32_t acc, int32_t m0, int32_t shift, int32_t lo, int32_t hi)
{
    if (shift <= 32) return (int32_t)nc_clamp64(nc_requantise(acc, m0, shift), lo, hi);
    const int32_t y = nc_requantise_above32(acc, m0, shift);
    return y < lo ? lo : (y > hi ? hi : y);
}

/* nc_int8_finish through nc_requantise_clamp (a hidden layer's clamp to [zero, 127] taken before adding zero). */
static inline int32_t nc_int8_finish_fast(const nc_dense_i8 *layer, int32_t acc, uint16_t o, int last)
{
    const int32_t m0 = layer->m0[o], shift = layer->shift[o], zero = layer->output_zero;
    return last ? nc_requantise_clamp(acc, m0, shift, -((int32_t)1 << 30), (int32_t)1 << 30)
                : nc_requantise_clamp(acc, m0, shift, 0, 127 - zero) + zero;
}

/* The observation's int8 inputs: the reference's steps, or in an optimised build nc_requantise_clamp's. */
static inline int32_t nc_int8_input(int32_t obs_q16, int32_t m0, int32_t shift)
{
#if NC_INT8_KERNEL_REFERENCE
    return (int32_t)nc_clamp64(nc_requantise(obs_q16, m0, shift), -127, 127);
#else
    return nc_requantise_clamp(obs_q16, m0, shift, -127, 127);
#endif
}

#endif
