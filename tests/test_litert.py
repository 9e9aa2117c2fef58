"""The LiteRT (TensorFlow Lite) int8 model of the int8 export (export/litert.py), `netcatch bench policy`'s
comparison: LiteRT runs our integers and agrees with our int8 twin (bit-exact with the C kernel) within the
stated tolerances on the small pursuer's stored calibration observations (real inputs).

Tolerances (LiteRT 2.4.1, pinned in requirements.lock): the reference kernels give our Q12 head bit for bit;
the actions (tanh) differ by at most TANH_STEPS Q15 steps with the reference kernels and with the default
interpreter (XNNPACK on the int8 layers), so the commands by at most that many 2^-16 of each command's range.
"""

from __future__ import annotations

import dataclasses
import subprocess

import numpy as np
import pytest

from netcatch.export import calibration, exporter, fixed_point, litert

from .conftest import REPO

EXPORT = REPO / "build" / "export" / "int8"
TANH_STEPS = 16  # measured: 5 (reference kernel), 14 (default); our table and TFLite's int16 TANH differ


@pytest.fixture(scope="module")
def model() -> fixed_point.Int8Model:
    subprocess.run(["make", "-s", "build/export/int8/nc_model.h"], cwd=REPO, check=True, capture_output=True,
                   timeout=900)
    return exporter.load_int8(EXPORT)


@pytest.fixture(scope="module")
def obs_q16() -> np.ndarray:
    obs, _ = calibration.load(calibration.STORE / "small_pursuer.json")
    return fixed_point.obs_to_q16(obs)  # 24,862 observations of evaluation rollouts


def _head_q12(model: fixed_point.Int8Model, obs_q16: np.ndarray) -> np.ndarray:
    """LiteRT's Q12 mean head (the tensor before TANH) with its reference kernels."""
    it = litert.interpreter(litert.build_model(model), "reference", preserve_tensors=True)
    head = next(t["index"] for t in it.get_tensor_details() if t["name"] == "mean_q12")
    inp = it.get_input_details()[0]["index"]
    out = []
    for row in litert.input_int8(model, obs_q16):
        it.set_tensor(inp, row[None])
        it.invoke()
        out.append(it.get_tensor(head)[0].copy())
    return np.array(out, np.int64)


def test_litert_reference_kernels_compute_our_integer_head_bit_for_bit(model, obs_q16):
    assert np.array_equal(_head_q12(model, obs_q16), np.clip(fixed_point.head_q12(model, obs_q16), -32768, 32767))


@pytest.mark.parametrize("kernels", ["default", "reference"])
def test_litert_int8_agrees_with_our_int8_twin_within_the_tanh_tables_difference(model, obs_q16, kernels):
    ours = fixed_point.tanh_q15(fixed_point.head_q12(model, obs_q16), model.tanh_table)
    theirs = litert.run_actions_q15(model, obs_q16, kernels=kernels).astype(np.int64)
    assert np.abs(theirs - ours).max() <= TANH_STEPS
    # In command units: at most TANH_STEPS 2^-16 of each command's range (plus the box mapping's rounding).
    commands = fixed_point.action_to_command_q16(model, theirs)
    agreement = litert.agreement(fixed_point.forward(model, obs_q16), commands)
    bound = (np.ceil(TANH_STEPS * model.command_span_q16 / 2**16) + 1) / fixed_point.Q16
    assert np.all(agreement["max"] <= bound), (agreement, bound)
    assert agreement["max"][0] < 0.02  # m/s^2 of thrust (the rates: < 0.004 rad/s)


def test_a_transposed_weight_matrix_is_caught(model, obs_q16):
    """Negative control: the second layer's 64 x 64 weights transposed in the .tflite only (same shape, so LiteRT
    accepts it) puts the actions far outside the tolerance."""
    transposed = dataclasses.replace(model, weights=(model.weights[0], np.ascontiguousarray(model.weights[1].T),
                                                     *model.weights[2:]))
    ours = fixed_point.tanh_q15(fixed_point.head_q12(model, obs_q16), model.tanh_table)
    theirs = litert.run_actions_q15(model, obs_q16, litert.build_model(transposed)).astype(np.int64)
    off = np.abs(theirs - ours).max(axis=1)
    assert np.mean(off > TANH_STEPS) > 0.5 and off.max() > 100 * TANH_STEPS


def test_bench_inputs_are_the_exports_self_test_vectors_and_the_empty_model_runs(model):
    bench = litert.bench_inputs_q16(EXPORT)
    assert bench.shape == (exporter.SELFTEST_N, 24)
    obs, _ = calibration.load(calibration.STORE / "small_pursuer.json")
    picked = obs[np.linspace(0, len(obs) - 1, exporter.SELFTEST_N).astype(int)]
    assert np.array_equal(bench, fixed_point.obs_to_q16(picked))
    latency = litert.invoke_latency(model, bench, calls=2000, repeats=3)
    assert 0 < latency["empty_ns"] < latency["raw_ns"]
