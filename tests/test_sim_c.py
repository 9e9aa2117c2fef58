"""The C simulator (sim_c/) is the same model as training/quadrotor.py: open-loop regression in float64
and float32, the physics checks of the JAX model through the bindings, NaN handling, the sanitised build,
and `netcatch sim rollout --engine c`."""

from __future__ import annotations

import math
import os
import subprocess
import sys

import numpy as np
import pytest

from netcatch import params as params_mod
from netcatch.sim_c import bindings
from netcatch.training import rollout as rollout_mod

from .conftest import REPO, run_cli

STEPS = 1000  # 10 s of 10 ms steps
START = [0.0, 0.0, 2.5]


def scenarios(p) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(0)
    g = p.sim.gravity_m_s2
    return {
        "hover": np.tile([g, 0.0, 0.0, 0.0], (STEPS, 1)),
        "aggressive": np.column_stack([rng.uniform(2, 25, STEPS), rng.uniform(-5, 5, (STEPS, 3))]),
        "saturating": np.column_stack([rng.choice([0.0, 100.0], STEPS), rng.choice([-20.0, 20.0], (STEPS, 3))]),
    }


def init_state(p, position=START) -> np.ndarray:
    return np.concatenate([position, [0.0] * 3, [1.0, 0.0, 0.0, 0.0], [0.0] * 3, [p.hover_motor_speed_rad_s] * 4])


def jax_trajectories(p, scen: dict[str, np.ndarray], float64: bool, tmp_path) -> dict[str, np.ndarray]:
    """The JAX engine on every scenario and delay (float64 needs its own process: x64 is process-wide)."""
    np.savez(tmp_path / "scen.npz", **scen)
    code = f"""
import numpy as np
from netcatch.training import precision
if {float64}:
    precision.enable_float64()
from netcatch import params as pm
from netcatch.training import rollout as ro
p = pm.load(None); d = np.load({str(tmp_path / 'scen.npz')!r}); out = {{}}
for k in d.files:
    for delay in (0.0, 0.02):
        cmds = np.column_stack([np.arange(len(d[k])) * p.dt_env_s, d[k]])
        out[f'{{k}}_{{delay}}'] = ro.rollout(p, {{'p': {START}}}, cmds, delay, {float64})[:, 1:]
np.savez({str(tmp_path / 'jax.npz')!r}, **out)
"""
    subprocess.run([sys.executable, "-c", code], check=True, timeout=600, cwd=REPO)
    data = np.load(tmp_path / "jax.npz")
    return {k: data[k] for k in data.files}


def test_open_loop_float64_matches_jax_to_1e9(params, tmp_path):
    scen = scenarios(params)
    reference = jax_trajectories(params, scen, True, tmp_path)
    worst = 0.0
    for name, commands in scen.items():
        for delay in (0.0, 0.02):
            c, status = bindings.rollout(init_state(params), commands, params.delay_steps(delay))
            j = reference[f"{name}_{delay}"]
            assert status == 0 and c.shape == j.shape
            pos, vel = np.abs(c[:, :3] - j[:, :3]).max(), np.abs(c[:, 3:6] - j[:, 3:6]).max()
            assert pos < 1e-9 and vel < 1e-9, (name, delay, pos, vel)
            worst = max(worst, pos)
    # Not vacuous: the aggressive runs leave the start far behind.
    assert np.abs(reference["aggressive_0.0"][:, :3] - START).max() > 10.0
    print(f"C vs JAX float64 over 10 s: worst position difference {worst:.2e} m")


FLOAT32_BOUND_M = 0.01  # measured 2026-12-14: 1.3e-3 m worst (aggressive, 10 s); docs/benchmarks.md


def test_open_loop_float32_bound(params, tmp_path):
    scen = {k: v for k, v in scenarios(params).items() if k != "saturating"}
    reference = jax_trajectories(params, scen, False, tmp_path)
    worst = {}
    for name, commands in scen.items():
        for delay in (0.0, 0.02):
            c, _ = bindings.rollout(init_state(params), commands, params.delay_steps(delay), float32=True)
            worst[f"{name}_{delay}"] = float(np.abs(c[:, :3] - reference[f"{name}_{delay}"][:, :3]).max())
    print("C vs JAX float32 over 10 s, worst position difference (m):", worst)
    assert max(worst.values()) < FLOAT32_BOUND_M
    assert worst["hover_0.0"] < 1e-4


# ----------------------------------------------------------------------------------------------
# The JAX model's physics checks, on the C engine
# ----------------------------------------------------------------------------------------------


def test_c_hover_holds_within_1mm(params):
    states, status = bindings.rollout(init_state(params, [0.0, 0.0, 2.0]), scenarios(params)["hover"], 0)
    assert status == 0 and np.abs(states[:, :3] - [0.0, 0.0, 2.0]).max() < 1e-3


def test_c_free_fall_is_exact_without_thrust_or_drag(params):
    # As the JAX test: no rotor thrust, no drag; explicit Euler gives v = -g n dt, p = -g dt^2 n (n - 1) / 2.
    plant = {"thrust_coeff": 0.0, "drag": [0.0, 0.0, 0.0], "mass": params.vehicle.mass_kg,
             "motor_time_constant": params.motor.time_constant_s}
    states, _ = bindings.rollout(init_state(params, [0.0, 0.0, 100.0]), scenarios(params)["hover"][:100], 0,
                                 plant=plant)
    n, dt, g = 1000, params.sim.dt_inner_s, params.sim.gravity_m_s2
    np.testing.assert_allclose(states[-1, 3:6], [0.0, 0.0, -g * n * dt], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(states[-1, 2], 100.0 - g * dt * dt * n * (n - 1) / 2, rtol=1e-12)


def test_c_minimum_thrust_falls(params):
    low = np.tile([params.action.thrust_mass_normalised_min_m_s2, 0.0, 0.0, 0.0], (100, 1))
    states, _ = bindings.rollout(init_state(params, [0.0, 0.0, 100.0]), low, 0)
    assert states[-1, 5] < -5.0 and abs(states[-1, 3]) < 1e-9  # 1 s: falling straight down


def test_c_roll_rate_step_response(params):
    cmd = np.tile([params.sim.gravity_m_s2, 5.0, 0.0, 0.0], (300, 1))
    states, _ = bindings.rollout(init_state(params, [0.0, 0.0, 2.0]), cmd, 0, inner_steps=1)
    rates = states[1:, 10]
    t90 = (np.argmax(rates >= 4.5) + 1) * params.sim.dt_inner_s
    assert 0.085 <= t90 <= 0.115 and 0.07 <= rates.max() / 5.0 - 1.0 <= 0.11


def test_c_airframe_rate_gain_is_the_plants_and_a_bad_one_is_refused(params):
    """The board's rate loop belongs to the airframe (a fitted one, params.toml [airframe_*]): the nominal gains
    reproduce the nominal rollout exactly, a higher roll gain rises faster, a bad plant is refused."""
    cmd = np.tile([params.sim.gravity_m_s2, 5.0, 0.0, 0.0], (60, 1))
    init = init_state(params, [0.0, 0.0, 2.0])
    nominal, _ = bindings.rollout(init, cmd, 0, inner_steps=1)
    same, _ = bindings.rollout(init, cmd, 0, inner_steps=1, plant={"rate_gain": list(params.autopilot.rate_gain_1_s)})
    stiff, _ = bindings.rollout(init, cmd, 0, inner_steps=1, plant={"rate_gain": [60.0, 20.0, 41.0]})
    np.testing.assert_array_equal(nominal, same)
    assert stiff[40, 10] > nominal[40, 10] + 0.5 and np.abs(stiff[:, 11]).max() < 1e-9
    with pytest.raises(bindings.SimError):
        bindings.rollout(init, cmd, 0, plant={"rate_gain": [float("nan"), 20.0, 41.0]})
    with pytest.raises(bindings.SimError):
        bindings.rollout(init, cmd, 0, plant={"rate_gain": [0.0, 20.0, 41.0]})
    with pytest.raises(bindings.SimError):
        bindings.plant_values({"rate_gains": [20.0, 20.0, 41.0]})


def test_c_plant_carries_its_motor_lag_decay_and_a_bad_one_is_refused(params):
    """The motor-lag decay exp(-dt / tau) is netcatch.params.plant_values's, the nominal one through the header and a
    given one in the plant beside its tau: C computes none of its own, and refuses one outside (0, 1)."""
    nominal = bindings.nominal_plant()
    assert nominal["drag"] == list(params.drag_coeff_n_s2_per_m2)
    assert nominal["motor_lag_decay"] == params.motor_lag_decay
    slow = params_mod.plant_values(params, 1.0, (1.0, 1.0, 1.0), 1.0, 2.0, math)
    lag = {"motor_time_constant": slow.motor_time_constant_s, "motor_lag_decay": slow.motor_lag_decay}
    cmd = np.tile([params.sim.gravity_m_s2, 5.0, 0.0, 0.0], (10, 1))
    init = init_state(params, [0.0, 0.0, 2.0])
    base, _ = bindings.rollout(init, cmd, 0, inner_steps=1)
    lagged, _ = bindings.rollout(init, cmd, 0, inner_steps=1, plant=lag)
    assert 0.0 < np.abs(lagged[-1, 13:] - init[13:]).max() < 0.7 * np.abs(base[-1, 13:] - init[13:]).max()
    for decay in (0.0, 1.0, float("nan")):
        with pytest.raises(bindings.SimError):
            bindings.rollout(init, cmd, 0, plant={**lag, "motor_lag_decay": decay})
    with pytest.raises(bindings.SimError, match="pair"):
        bindings.plant_values({"motor_time_constant": slow.motor_time_constant_s})


@pytest.mark.parametrize("delay_ms", [0, 10, 20, 25])
def test_c_command_delay_is_exact(params, delay_ms):
    g, issue_at = params.sim.gravity_m_s2, 7
    hover = np.tile([g, 0.0, 0.0, 0.0], (issue_at + 40, 1))
    climb = hover.copy()
    climb[issue_at:, 0] = g + 5.0
    a, _ = bindings.rollout(init_state(params), hover, delay_ms, inner_steps=1)
    b, _ = bindings.rollout(init_state(params), climb, delay_ms, inner_steps=1)
    first_change = int(np.argmax(np.any(a[1:, 13:17] != b[1:, 13:17], axis=1)))
    assert first_change == issue_at + delay_ms


def test_nan_command_is_reported_not_propagated_silently(params):
    cmds = scenarios(params)["hover"][:50].copy()
    cmds[20, 2] = np.nan
    states, status = bindings.rollout(init_state(params), cmds, 0)
    assert status == bindings.NON_FINITE
    assert np.all(np.isfinite(states[:21])) and np.all(np.isnan(states[22:]))


def test_delay_outside_the_line_is_an_error(params):
    with pytest.raises(bindings.SimError, match="delay"):
        bindings.rollout(init_state(params), scenarios(params)["hover"][:2], params.max_command_delay_steps + 1)


def test_library_and_python_share_one_parameter_file():
    from netcatch import params as params_mod
    from netcatch.codegen import params_fingerprint

    assert bindings.params_fingerprint() == params_fingerprint(params_mod.load())


@pytest.mark.skipif("NETCATCH_SIM_LIBRARY" in os.environ, reason="already inside the sanitised run")
def test_sanitised_build_passes_the_physics_checks():
    """The physics checks above (test_c_*), against the ASan/UBSan build of the library (LD_PRELOAD-ed runtime)."""
    bindings.build()
    asan = subprocess.run(["gcc", "-print-file-name=libasan.so"], capture_output=True, text=True).stdout.strip()
    ubsan = subprocess.run(["gcc", "-print-file-name=libubsan.so"], capture_output=True, text=True).stdout.strip()
    env = {**os.environ, "LD_PRELOAD": f"{asan} {ubsan}", "ASAN_OPTIONS": "detect_leaks=0",
           "UBSAN_OPTIONS": "halt_on_error=1", "NETCATCH_SIM_LIBRARY": str(bindings.BUILD / "libnc_sim_sanitize.so")}
    out = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", __file__, "-k",
                          "test_c_ or nan_command"], cwd=REPO, env=env, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    assert "passed" in out.stdout and "ERROR: AddressSanitizer" not in out.stderr


def test_cli_engine_c_writes_the_same_columns(tmp_path, params):
    (tmp_path / "init.json").write_text('{"p": [0, 0, 2]}')
    rows = ["t,c,wx,wy,wz"] + [f"{i * 0.01:.2f},12.0,0.5,0.0,0.1" for i in range(50)]
    (tmp_path / "cmds.csv").write_text("\n".join(rows) + "\n")
    outs = {}
    for engine in ("jax", "c"):
        out = tmp_path / f"{engine}.csv"
        result = run_cli("sim", "rollout", "--engine", engine, "--init", str(tmp_path / "init.json"), "--commands",
                         str(tmp_path / "cmds.csv"), "--out", str(out))
        assert result.returncode == 0, result.stderr
        outs[engine] = np.loadtxt(out, delimiter=",", skiprows=1)
        assert out.read_text().splitlines()[0] == ",".join(rollout_mod.TRAJ_COLUMNS)
    assert outs["c"].shape == outs["jax"].shape == (51, 18)
    assert np.abs(outs["c"][:, 1:4] - outs["jax"][:, 1:4]).max() < 1e-4  # float32 engines
