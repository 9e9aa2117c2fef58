"""The integer-only policy (export.md section 2) and its numpy twin, bit for bit the C kernel's arithmetic.

Scheme (TFLite Micro / CMSIS-NN int8 with one rounding rule):
- input: the 24 observations arrive as int32 Q16 (obs * 2^16, rounded half away from zero); each
  feature has its own calibrated scale S_in[k], folded into the first layer's weights, and is
  requantised to int8 (zero point 0) with a stored multiplier;
- weights int8 in [-127, 127], symmetric, one scale per output channel; biases int32 at S_x S_w[c];
- hidden activations int8, asymmetric (ReLU range [0, max] -> zero point -128), calibrated;
- acc[c] = q_b[c] + sum_k q_w[c,k] (q_x[k] - Z_x) in int32 (the exporter proves it cannot overflow);
- requantise with SINGLE rounding: y = (acc * M0 + 2^(s - 1)) >> s, s = 31 - e, in 64 bits, where
  M = S_x S_w[c] / S_y = M0 2^(e - 31), M0 in [2^30, 2^31) (computed in double from the stored
  float32 scales, stored as integers, never recomputed on the target). `>>` is a floor shift (numpy
  and `nc_shift_right_floor` in C);
- the mean head keeps 12 fractional bits (Q12 pre-activation, int32), tanh is a 257-entry Q15 table
  over [0, 8] with linear interpolation, and the action box mapping is Q16 fixed point.
TFLM and CMSIS-NN round twice (gemmlowp's SaturatingRoundingDoublingHighMul, then a rounding shift):
that disagrees with the single rounding here on a fraction of a percent of outputs by one step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

Q16 = 1 << 16
HEAD_FRAC_BITS = 12  # the mean head's pre-activation is Q12
TANH_TABLE_STEPS_PER_UNIT = 32  # table step 1/32 over [0, 8]
TANH_TABLE_SIZE = 8 * TANH_TABLE_STEPS_PER_UNIT + 1
TANH_ONE_Q15 = 32767
INT8_MIN, INT8_MAX = -128, 127


def round_half_away(x: np.ndarray | float) -> np.ndarray:
    """Round half away from zero (numpy's round is half to even), as int64."""
    x = np.asarray(x, np.float64)
    return (np.sign(x) * np.floor(np.abs(x) + 0.5)).astype(np.int64)


def quantise_multiplier(m: float) -> tuple[int, int]:
    """(M0, shift) with m = M0 / 2^shift, M0 in [2^30, 2^31); shift = 31 - e."""
    if not (m > 0.0 and math.isfinite(m)):
        raise ValueError(f"multiplier {m} must be positive and finite")
    frac, e = math.frexp(m)  # m = frac 2^e, frac in [0.5, 1)
    m0 = int(round_half_away(frac * (1 << 31)))
    if m0 == 1 << 31:
        m0, e = m0 // 2, e + 1
    shift = 31 - e
    if not 1 <= shift <= 62:
        raise ValueError(f"multiplier {m} needs shift {shift}, outside 1..62")
    return m0, shift


def requantise(acc: np.ndarray, m0: np.ndarray, shift: np.ndarray) -> np.ndarray:
    """(acc * M0 + 2^(shift - 1)) >> shift in int64 (floor shift: numpy's >> on int64 is arithmetic)."""
    acc = np.asarray(acc, np.int64)
    shift = np.asarray(shift, np.int64)
    return (acc * np.asarray(m0, np.int64) + (np.int64(1) << (shift - 1))) >> shift


def tanh_table() -> np.ndarray:
    x = np.arange(TANH_TABLE_SIZE, dtype=np.float64) / TANH_TABLE_STEPS_PER_UNIT
    return np.minimum(round_half_away(np.tanh(x) * TANH_ONE_Q15), TANH_ONE_Q15).astype(np.int32)


def tanh_q15(pre_q12: np.ndarray, table: np.ndarray) -> np.ndarray:
    """Q12 -> Q15 tanh by linear interpolation in the table (all intermediate values non-negative)."""
    step_bits = HEAD_FRAC_BITS - int(math.log2(TANH_TABLE_STEPS_PER_UNIT))  # Q12 units per table step: 2^7
    pre = np.asarray(pre_q12, np.int64)
    mag = np.minimum(np.abs(pre), (TANH_TABLE_SIZE - 1) << step_bits)
    idx = np.minimum(mag >> step_bits, TANH_TABLE_SIZE - 2)
    frac = mag - (idx << step_bits)
    lo, hi = table[idx].astype(np.int64), table[idx + 1].astype(np.int64)
    y = lo + (((hi - lo) * frac + (1 << (step_bits - 1))) >> step_bits)
    return np.where(pre < 0, -y, y)


@dataclass(frozen=True)
class Int8Model:
    """Everything the integer kernel needs; the exporter writes exactly these numbers into C."""

    input_m0: np.ndarray  # (24,) int32: Q16 observation -> int8 input
    input_shift: np.ndarray  # (24,) int32
    weights: tuple[np.ndarray, ...]  # per layer (n_out, n_in) int8
    biases: tuple[np.ndarray, ...]  # per layer (n_out,) int32
    m0: tuple[np.ndarray, ...]  # per layer (n_out,) int32
    shift: tuple[np.ndarray, ...]  # per layer (n_out,) int32
    input_zero: tuple[int, ...]  # per layer: zero point of its input
    output_zero: tuple[int, ...]  # per hidden layer: zero point of its output (the ReLU floor)
    tanh_table: np.ndarray  # (257,) int32 Q15
    command_low_q16: np.ndarray  # (4,) int32
    command_span_q16: np.ndarray  # (4,) int64 (high - low) in Q16
    command_high_q16: np.ndarray  # (4,) int32
    scales: dict  # float32 scales the multipliers came from (provenance; not used on the target)


def obs_to_q16(obs: np.ndarray) -> np.ndarray:
    """The float-to-fixed step in front of the integer kernel (in the firmware's port, not its core)."""
    clipped = np.clip(np.asarray(obs, np.float64), -32767.0, 32767.0)
    return round_half_away(clipped * Q16).astype(np.int32)


def integer_matmul(x: np.ndarray, w: np.ndarray) -> np.ndarray:
    """x @ w of integer arrays as int64, computed by float64 BLAS: exact, because every product and partial
    sum is an integer below 2^53 in magnitude (checked from the operands' magnitudes), so the result does not
    depend on the BLAS kernel's order or FMA use; numpy's int64 matmul has no BLAS and is 20-50 times slower
    (closed-loop int8 evaluation)."""
    x, w = np.asarray(x, np.float64), np.asarray(w, np.float64)
    bound = x.shape[-1] * (float(np.max(np.abs(x), initial=0.0)) * float(np.max(np.abs(w), initial=0.0)))
    if bound >= 2.0**53:
        raise ValueError(f"integer matmul could reach {bound:.3g}: float64 sums would no longer be exact")
    return (x @ w).astype(np.int64)


def ordered_matmul(x: np.ndarray, w: np.ndarray, block_rows: int = 256) -> np.ndarray:
    """x @ w in float64 for real (non-integer) operands, every output summed in input order from 0 with one
    rounding per multiply and per add, in elementwise numpy (no BLAS): IEEE 754 fixes each result, so every
    machine gives the same bits. BLAS does not: OpenBLAS picks its kernel (FMA, blocking, SIMD width) by CPU, and
    its float64 products differ in the last bits between kernels. Rows go in blocks that stay in cache."""
    x, w = np.asarray(x, np.float64), np.asarray(w, np.float64)
    out = np.empty((x.shape[0], w.shape[1]))
    for start in range(0, x.shape[0], block_rows):
        xt = np.ascontiguousarray(x[start:start + block_rows].T)
        acc = np.zeros((xt.shape[1], w.shape[1]))
        term = np.empty_like(acc)
        for k in range(w.shape[0]):
            np.multiply(xt[k][:, None], w[k], out=term)  # a multiply, then an add: numpy never fuses the two
            acc += term
        out[start:start + block_rows] = acc
    return out


def column_means(a: np.ndarray) -> np.ndarray:
    """Mean of each column of a (N, n) float64 array, summed pairwise in a fixed pairing (row i with row
    i + N/2, halving until one row is left) by elementwise numpy: the same bits on every machine."""
    a = np.asarray(a, np.float64)
    n = a.shape[0]
    if n == 0:
        raise ValueError("no rows to average")
    while a.shape[0] > 1:
        half = a.shape[0] // 2
        head = a[:half] + a[half:2 * half]
        a = np.concatenate([head, a[2 * half:]]) if a.shape[0] % 2 else head
    return a[0] / n


def upper_cholesky_of_inverse(h: np.ndarray) -> np.ndarray:
    """U upper triangular with H^-1 = U^T U (H symmetric positive definite), in fixed-order float64 elementwise
    numpy, no LAPACK (whose blocked factorisations run CPU-picked BLAS kernels): with J the order reversal,
    J H J = L L^T (Cholesky, outer-product form) and U = J L^-1 J. No explicit inverse of H is formed."""
    a = np.array(np.asarray(h, np.float64)[::-1, ::-1])
    n = a.shape[0]
    low = np.zeros((n, n))
    for j in range(n):
        if not a[j, j] > 0.0:
            raise ValueError(f"H is not positive definite (pivot {j} is {a[j, j]})")
        low[j, j] = math.sqrt(a[j, j])
        low[j + 1:, j] = a[j + 1:, j] / low[j, j]
        a[j + 1:, j + 1:] -= np.outer(low[j + 1:, j], low[j + 1:, j])
    inv = np.eye(n)  # L^-1 by forward substitution, one finished row per step
    for k in range(n):
        inv[k] /= low[k, k]
        inv[k + 1:] -= np.outer(low[k + 1:, k], inv[k])
    return np.ascontiguousarray(inv[::-1, ::-1])


def forward(model: Int8Model, obs_q16: np.ndarray) -> np.ndarray:
    """(..., 24) int32 Q16 observations -> (..., 4) int32 Q16 commands: the C kernel's arithmetic."""
    return action_to_command_q16(model, tanh_q15(head_q12(model, obs_q16), model.tanh_table))


def head_q12(model: Int8Model, obs_q16: np.ndarray) -> np.ndarray:
    """(..., 24) int32 Q16 observations -> (..., 4) int64 Q12 pre-activations of the mean head (forward's layers)."""
    x = requantise(obs_q16, model.input_m0, model.input_shift)
    x = np.clip(x, -INT8_MAX, INT8_MAX)  # symmetric input: zero point 0
    n_layers = len(model.weights)
    for layer in range(n_layers):
        acc = model.biases[layer].astype(np.int64) + integer_matmul(x - model.input_zero[layer], model.weights[layer].T)
        y = requantise(acc, model.m0[layer], model.shift[layer])
        if layer < n_layers - 1:
            x = np.clip(y + model.output_zero[layer], model.output_zero[layer], INT8_MAX)  # ReLU = clamp at Z
        else:
            x = np.clip(y, -(1 << 30), 1 << 30)
    return x[..., :4]


def action_to_command_q16(model: Int8Model, action_q15: np.ndarray) -> np.ndarray:
    """(..., 4) Q15 actions in [-1, 1] -> (..., 4) int32 Q16 commands: the action box mapping (forward's last step)."""
    action_q15 = np.asarray(action_q15, np.int64)
    cmd = model.command_low_q16 + (((action_q15 + (1 << 15)) * model.command_span_q16 + (1 << 15)) >> 16)
    return np.clip(cmd, model.command_low_q16, model.command_high_q16).astype(np.int32)


WEIGHT_ROUNDINGS = ("gptq", "nearest")


def round_weights_gptq(w_real: np.ndarray, w_scale: np.ndarray, x_int: np.ndarray,
                       damping: float = 0.01) -> np.ndarray:
    """int8 weights (n_in, n_out) for real weights w_real on integer inputs x_int (N, n_in), per-channel w_scale.

    GPTQ (Frantar et al. 2022; Optimal Brain Quantisation): inputs are rounded one at a time, and each
    one's rounding error is pushed onto the weights of the inputs not yet rounded, in proportion to how
    those inputs co-vary on the calibration set (the inverse Hessian of the layer's squared output error,
    H = X^T X). Same grid and range as nearest rounding; smaller error in the layer's output. H is exact
    (integer inputs, sums below 2^53); its inverse's Cholesky factor and every later step are fixed-order
    float64 (upper_cholesky_of_inverse), so the integers are the same on any machine. An input the
    calibration set never excites keeps nearest rounding."""
    x = np.asarray(x_int, np.float64)
    if not np.array_equal(x, np.round(x)):
        raise ValueError("GPTQ needs integer layer inputs (H = X^T X is then exact)")
    h = integer_matmul(x.T, x).astype(np.float64)
    h[np.diag_indices_from(h)] += damping * max(math.fsum(np.diag(h).tolist()) / h.shape[0], 1.0)
    upper = upper_cholesky_of_inverse(h)  # H^-1 = U^T U
    w = np.asarray(w_real, np.float64).copy()
    scale = np.asarray(w_scale, np.float64)
    q = np.zeros(w.shape, np.int64)
    for i in range(w.shape[0]):
        q[i] = np.clip(round_half_away(w[i] / scale), -INT8_MAX, INT8_MAX)
        error = (w[i] - q[i] * scale) / upper[i, i]
        w[i + 1:] -= np.outer(upper[i, i + 1:], error)
    return q


def quantise(kernels: list[np.ndarray], biases: list[np.ndarray], calibration_obs: np.ndarray,
             command_low: tuple[float, ...], command_high: tuple[float, ...],
             weight_rounding: str = "gptq") -> Int8Model:
    """Per-channel int8 weights and calibrated activation scales for an MLP (kernels (n_in, n_out)).

    Only the first 4 outputs of the last layer (the action means) are kept. weight_rounding "nearest"
    rounds each weight on its own (TFLite's converter); "gptq" rounds them against the calibration
    set's inputs of each layer, as the integer twin computes them (round_weights_gptq), and then
    corrects each bias by the mean error of its channel's pre-activation against the float network
    (Nagel et al. 2019's bias correction, measured rather than estimated). Both keep the scheme."""
    if weight_rounding not in WEIGHT_ROUNDINGS:
        raise ValueError(f"weight rounding {weight_rounding!r} is not one of {WEIGHT_ROUNDINGS}")
    kernels = [np.asarray(k, np.float64) for k in kernels]
    biases = [np.asarray(b, np.float64) for b in biases]
    kernels[-1], biases[-1] = kernels[-1][:, :4], biases[-1][:4]
    obs = np.asarray(calibration_obs, np.float64)

    in_scale = (np.maximum(np.abs(obs).max(axis=0), 1e-3) / INT8_MAX).astype(np.float32)
    input_mult = [quantise_multiplier(1.0 / (Q16 * float(s))) for s in in_scale]
    input_m0 = np.array([m for m, _ in input_mult], np.int32)
    input_shift = np.array([s for _, s in input_mult], np.int32)

    # Float activations of the calibration set give each hidden layer's range (and the bias targets); summed in
    # a fixed order, not by BLAS, so the ranges and targets are the same bits on every machine.
    x_float = obs
    act_max, pre_float = [], []
    for k, b in zip(kernels, biases, strict=True):
        pre_float.append(ordered_matmul(x_float, k) + b)
        x_float = np.maximum(pre_float[-1], 0.0)
        act_max.append(float(np.max(x_float)))

    # The integer inputs of each layer as the twin computes them (for gptq and the bias correction).
    x_int = np.clip(requantise(obs_to_q16(obs), input_m0, input_shift), -INT8_MAX, INT8_MAX)
    weights, q_biases, m0s, shifts, in_zero, out_zero = [], [], [], [], [], []
    x_scale, x_zero = np.float32(1.0), 0  # layer 0 input: int8 of obs / S_in[k], S_in folded into W
    scales: dict = {"input": in_scale.tolist(), "weights": [], "activations": []}
    for layer, (k, b) in enumerate(zip(kernels, biases, strict=True)):
        w_real = k * in_scale[:, None].astype(np.float64) if layer == 0 else k
        w_scale = (np.maximum(np.abs(w_real).max(axis=0), 1e-12) / INT8_MAX).astype(np.float32)  # per output
        acc_scale = float(x_scale) * w_scale.astype(np.float64)
        x_centred = x_int - x_zero
        if weight_rounding == "gptq":
            q_w = round_weights_gptq(w_real, w_scale, x_centred).T.astype(np.int8)
            # Exact integer accumulator without the bias, then the bias that centres its error.
            q_b = round_half_away(column_means(pre_float[layer] / acc_scale - integer_matmul(x_centred, q_w.T)))
        else:
            q_w = np.clip(round_half_away(w_real / w_scale.astype(np.float64)), -INT8_MAX, INT8_MAX).T.astype(np.int8)
            q_b = round_half_away(b / acc_scale)
        last = layer == len(kernels) - 1
        if last:
            y_scale, y_zero = np.float32(2.0 ** -HEAD_FRAC_BITS), 0
        else:
            y_scale, y_zero = np.float32(max(act_max[layer], 1e-6) / 255.0), INT8_MIN
        mults = [quantise_multiplier(float(x_scale) * float(ws) / float(y_scale)) for ws in w_scale]
        # No int32 overflow: |acc| <= |q_b| + n_in * 127 * 255.
        worst = np.abs(q_b).max() + k.shape[0] * INT8_MAX * 255
        if worst >= 2**31:
            raise ValueError(f"layer {layer}: accumulator could reach {worst}, beyond int32")
        weights.append(q_w)
        q_biases.append(q_b.astype(np.int32))
        m0s.append(np.array([m for m, _ in mults], np.int32))
        shifts.append(np.array([s for _, s in mults], np.int32))
        in_zero.append(x_zero)
        if not last:
            out_zero.append(y_zero)
            acc = q_biases[-1].astype(np.int64) + integer_matmul(x_int - x_zero, q_w.T)
            x_int = np.clip(requantise(acc, m0s[-1], shifts[-1]) + y_zero, y_zero, INT8_MAX)
        scales["weights"].append(w_scale.tolist())
        scales["activations"].append(float(y_scale))
        x_scale, x_zero = y_scale, y_zero

    low = round_half_away(np.asarray(command_low) * Q16)
    high = round_half_away(np.asarray(command_high) * Q16)
    return Int8Model(
        input_m0=input_m0, input_shift=input_shift,
        weights=tuple(weights), biases=tuple(q_biases), m0=tuple(m0s), shift=tuple(shifts),
        input_zero=tuple(in_zero), output_zero=tuple(out_zero), tanh_table=tanh_table(),
        command_low_q16=low.astype(np.int32), command_span_q16=(high - low).astype(np.int64),
        command_high_q16=high.astype(np.int32), scales=scales,
    )
