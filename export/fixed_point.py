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


def forward(model: Int8Model, obs_q16: np.ndarray) -> np.ndarray:
    """(..., 24) int32 Q16 observations -> (..., 4) int32 Q16 commands: the C kernel's arithmetic."""
    x = requantise(obs_q16, model.input_m0, model.input_shift)
    x = np.clip(x, -INT8_MAX, INT8_MAX)  # symmetric input: zero point 0
    n_layers = len(model.weights)
    for layer in range(n_layers):
        w = model.weights[layer].astype(np.int64)
        acc = model.biases[layer].astype(np.int64) + (x - model.input_zero[layer]) @ w.T
        y = requantise(acc, model.m0[layer], model.shift[layer])
        if layer < n_layers - 1:
            x = np.clip(y + model.output_zero[layer], model.output_zero[layer], INT8_MAX)  # ReLU = clamp at Z
        else:
            x = np.clip(y, -(1 << 30), 1 << 30)
    action_q15 = tanh_q15(x[..., :4], model.tanh_table)
    cmd = model.command_low_q16 + (((action_q15 + (1 << 15)) * model.command_span_q16 + (1 << 15)) >> 16)
    return np.clip(cmd, model.command_low_q16, model.command_high_q16).astype(np.int32)


def quantise(kernels: list[np.ndarray], biases: list[np.ndarray], calibration_obs: np.ndarray,
             command_low: tuple[float, ...], command_high: tuple[float, ...]) -> Int8Model:
    """Per-channel int8 weights and calibrated activation scales for an MLP (kernels (n_in, n_out)).

    Only the first 4 outputs of the last layer (the action means) are kept."""
    kernels = [np.asarray(k, np.float64) for k in kernels]
    biases = [np.asarray(b, np.float64) for b in biases]
    kernels[-1], biases[-1] = kernels[-1][:, :4], biases[-1][:4]
    obs = np.asarray(calibration_obs, np.float64)

    in_scale = (np.maximum(np.abs(obs).max(axis=0), 1e-3) / INT8_MAX).astype(np.float32)
    input_mult = [quantise_multiplier(1.0 / (Q16 * float(s))) for s in in_scale]

    # Float activations of the calibration set give each hidden layer's range.
    x = obs
    act_max = []
    for k, b in zip(kernels[:-1], biases[:-1], strict=True):
        x = np.maximum(x @ k + b, 0.0)
        act_max.append(float(np.max(x)))

    weights, q_biases, m0s, shifts, in_zero, out_zero = [], [], [], [], [], []
    x_scale, x_zero = np.float32(1.0), 0  # layer 0 input: int8 of obs / S_in[k], S_in folded into W
    scales: dict = {"input": in_scale.tolist(), "weights": [], "activations": []}
    for layer, (k, b) in enumerate(zip(kernels, biases, strict=True)):
        w_real = k * in_scale[:, None].astype(np.float64) if layer == 0 else k
        w_scale = (np.maximum(np.abs(w_real).max(axis=0), 1e-12) / INT8_MAX).astype(np.float32)  # per output
        q_w = np.clip(round_half_away(w_real / w_scale.astype(np.float64)), -INT8_MAX, INT8_MAX).T.astype(np.int8)
        acc_scale = float(x_scale) * w_scale.astype(np.float64)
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
        scales["weights"].append(w_scale.tolist())
        scales["activations"].append(float(y_scale))
        x_scale, x_zero = y_scale, y_zero

    low = round_half_away(np.asarray(command_low) * Q16)
    high = round_half_away(np.asarray(command_high) * Q16)
    return Int8Model(
        input_m0=np.array([m for m, _ in input_mult], np.int32),
        input_shift=np.array([s for _, s in input_mult], np.int32),
        weights=tuple(weights), biases=tuple(q_biases), m0=tuple(m0s), shift=tuple(shifts),
        input_zero=tuple(in_zero), output_zero=tuple(out_zero), tanh_table=tanh_table(),
        command_low_q16=low.astype(np.int32), command_span_q16=(high - low).astype(np.int64),
        command_high_q16=high.astype(np.int32), scales=scales,
    )
