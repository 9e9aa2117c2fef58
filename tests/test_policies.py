"""Heuristic baselines and the evaluator (interception.md sections 6 and 7)."""

from __future__ import annotations

import dataclasses
import json
import typing

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from netcatch import policy_specs
from netcatch.training import evaluate, policies, stats, task
from tests.conftest import run_cli


def test_frpn_is_finite_at_zero_relative_velocity_and_zero_range(params):
    zero = jnp.zeros(3)
    for offset, rel_v in [(jnp.asarray([3.0, 0.0, 0.0]), zero), (zero, jnp.asarray([1.0, 2.0, 0.0])), (zero, zero)]:
        a = np.asarray(policies.frpn_acceleration(params, offset, rel_v))
        assert np.isfinite(a).all() and np.linalg.norm(a) <= params.baselines.frpn_accel_max_m_s2 + 1e-4
    # At zero relative velocity only the pure-pursuit term W dp acts, towards the evader.
    a = np.asarray(policies.frpn_acceleration(params, jnp.asarray([0.5, 0.0, 0.0]), zero))
    np.testing.assert_allclose(a, [19.7 * 0.051 * 0.5, 0.0, 0.0], rtol=1e-5)


def test_frpn_leads_a_crossing_target(params):
    a = np.asarray(policies.frpn_acceleration(params, jnp.asarray([5.0, 0.0, 0.0]), jnp.asarray([0.0, 2.0, 0.0])))
    assert a[1] > 0.0  # accelerates towards where the target is going


def test_apf_pushes_away_from_a_wall_it_approaches(params):
    arena = params.arena_small  # zone face at x = +3
    pursuer_offset = jnp.asarray([-2.0, 0.0, 0.0])  # pursuer behind: escape points at the +x face
    far = np.asarray(policies.apf_velocity(params, arena, jnp.asarray([0.0, 0.0, 2.5]), pursuer_offset))
    near = np.asarray(policies.apf_velocity(params, arena, jnp.asarray([2.75, 0.0, 2.5]), pursuer_offset))
    assert far[0] == pytest.approx(arena.heuristic_speed_m_s, rel=1e-5)
    assert near[0] < 0.0  # the wall term wins close to the face
    np.testing.assert_allclose(np.linalg.norm(near), arena.heuristic_speed_m_s, rtol=1e-5)


def test_ppa_flies_pp_faster_far_away_and_slower_near_the_target(params):
    arena = params.arena_small
    for range_m, speed in ((5.0, arena.approach_speed_far_m_s), (1.0, arena.approach_gain_1_s * 1.0),
                           (0.1, arena.approach_speed_min_m_s)):
        assert float(policies.pursuit_speed_m_s(arena, jnp.asarray(range_m), approach=True)) == \
            pytest.approx(speed, rel=1e-6)
        assert float(policies.pursuit_speed_m_s(arena, jnp.asarray(range_m), approach=False)) == \
            pytest.approx(arena.heuristic_speed_m_s)


def test_ppa_leads_a_crossing_target_by_its_lead_gain_and_never_beyond_its_far_speed(params):
    arena = dataclasses.replace(params.arena_large, approach_lead_gain=0.5)
    crossing = jnp.asarray([0.0, 4.0, 0.0])  # the target flies across the line of sight

    def velocity(a: typing.Any, range_m: float, approach: bool = True) -> np.ndarray:
        return np.asarray(policies.pursuit_velocity_m_s(a, jnp.asarray([range_m, 0.0, 0.0]), crossing, approach))

    near_speed = arena.approach_gain_1_s * 1.0  # below the far speed even with the lead added
    np.testing.assert_allclose(velocity(arena, 1.0), [near_speed, 0.5 * 4.0, 0.0], rtol=1e-6)
    far = velocity(arena, 8.0)  # 10 m/s along the line of sight + 2 m/s across: saturated
    assert far[1] > 0.0
    assert np.linalg.norm(far) == pytest.approx(arena.approach_speed_far_m_s, rel=1e-6)
    # No lead gain, or plain PP: straight along the line of sight.
    for a, approach in ((dataclasses.replace(arena, approach_lead_gain=0.0), True), (arena, False)):
        assert velocity(a, 8.0, approach)[1] == 0.0


@pytest.mark.parametrize("arena", ["small", "large"])
def test_ppa_catches_more_apf_episodes_than_pp_and_crashes_less(params, arena):
    # The reason the teacher exists (policies.py): same seeds, 1,000 episodes; measured (seed 777) 83.8 vs 74.7 %
    # catches and 3.6 vs 6.3 % pursuer crashes on 2,000 in the small arena, 70.9 vs 52.5 % and 3.4 vs 6.9 % on
    # 1,000 in the large one.
    apf = policy_specs.load_policy("apf", "evader", params, arena)
    rates = {}
    for name in ("pp", "ppa"):
        pursuer = policy_specs.load_policy(name, "pursuer", params, arena)
        reasons, _ = evaluate.run_episodes(params, arena, pursuer, apf, 1000, 5, 1000)
        rates[name] = (np.mean(reasons == task.CATCH), np.mean(reasons == task.PURSUER_CRASH))
    assert rates["ppa"][0] > rates["pp"][0] + 0.04
    assert rates["ppa"][1] < rates["pp"][1]


def test_hover_holds_its_spawn_point_within_5cm_over_10s(params):
    hover = policy_specs.load_policy("hover", "evader", params, "small")
    keys = jax.random.split(jax.random.PRNGKey(7), 32)
    state, obs = jax.vmap(lambda k: task.reset(params, "small", k))(keys)
    spawn = state.drones.position_m[:, 1]
    pol = hover.init(obs[:, 1])
    pol_p = hover.init(obs[:, 0])  # the pursuer hovers too, so the episode runs the full 10 s

    @jax.jit
    def run(state, obs, pol, pol_p):
        def body(c, _):
            state, obs, pol, pol_p = c
            pol_p, a_p = hover.act(pol_p, obs[:, 0], None)
            pol, a_e = hover.act(pol, obs[:, 1], None)
            r = jax.vmap(lambda s, a: task.step(params, "small", s, a))(state, jnp.stack([a_p, a_e], 1))
            return (r.state, r.obs, pol, pol_p), r.state.drones.position_m[:, 1]

        return jax.lax.scan(body, (state, obs, pol, pol_p), None, length=params.episode_steps)[1]

    positions = np.asarray(run(state, obs, pol, pol_p))
    deviation = np.linalg.norm(positions - np.asarray(spawn)[None], axis=-1)
    assert deviation.max() < 0.05, deviation.max()


def test_pure_pursuit_catches_a_hovering_evader(params):
    pp = policy_specs.load_policy("pp", "pursuer", params, "small")
    hover = policy_specs.load_policy("hover", "evader", params, "small")
    reasons, steps = evaluate.run_episodes(params, "small", pp, hover, 1000, seed=1, chunk=1000)
    catch_rate = np.mean(reasons == task.CATCH)
    assert catch_rate > 0.90, catch_rate
    assert (steps[reasons == task.CATCH] > 0).all()


def test_same_seed_same_metrics_different_seed_different_episodes(params):
    pp = policy_specs.load_policy("frpn", "pursuer", params, "small")
    apf = policy_specs.load_policy("apf", "evader", params, "small")
    a = evaluate.run_episodes(params, "small", pp, apf, 100, seed=3, chunk=64)
    b = evaluate.run_episodes(params, "small", pp, apf, 100, seed=3, chunk=100)  # chunking does not matter
    c = evaluate.run_episodes(params, "small", pp, apf, 100, seed=4, chunk=100)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    assert not np.array_equal(a[1], c[1])


def test_summary_statistics():
    reasons = np.array([task.CATCH, task.CATCH, task.TIMEOUT, task.PURSUER_CRASH, task.EVADER_CRASH,
                        task.DOUBLE_CRASH])
    steps = np.array([100, 300, 1000, 50, 20, 10])
    m = stats.summarise(reasons, steps, 0.01, 10.0)
    assert m["episodes"] == 6 and m["catch_rate"] == pytest.approx(2 / 6)
    assert m["evade_rate"] == pytest.approx(2 / 6) and m["timeout_rate"] == pytest.approx(1 / 6)
    assert m["double_crash_rate"] == pytest.approx(1 / 6)
    assert m["ttc_catches_mean_s"] == pytest.approx(2.0)
    ttc = np.array([1.0, 3.0, 10.0, 10.0, 10.0, 10.0])
    assert m["ttc_censored_mean_s"] == pytest.approx(ttc.mean()) and m["ttc_censored_std_s"] == pytest.approx(ttc.std())
    lo, hi = m["catch_rate_ci95"]
    assert lo < 2 / 6 < hi
    lo, hi = stats.wilson_interval(0, 1000)
    assert lo == pytest.approx(0.0, abs=1e-12) and 0.0 < hi < 0.005
    assert stats.wilson_interval(500, 1000) == pytest.approx((0.469, 0.531), abs=1e-3)


def test_eval_cli_writes_the_json(tmp_path):
    out = tmp_path / "m.json"
    result = run_cli("eval", "--arena", "small", "--pursuer", "pp", "--evader", "apf", "--episodes", "64",
                     "--seed", "2", "--json", str(out))
    assert result.returncode == 0, result.stderr
    m = json.loads(out.read_text())
    for key in ["episodes", "catch_rate", "evade_rate", "timeout_rate", "pursuer_crash_rate", "evader_crash_rate",
                "double_crash_rate", "ttc_censored_mean_s", "ttc_censored_std_s", "ttc_catches_mean_s", "config",
                "seed", "versions", "catch_rate_ci95", "double_crash_rate_ci95"]:
        assert key in m, key
    assert m["episodes"] == 64 and m["seed"] == 2
    rates = m["catch_rate"] + m["evade_rate"] + m["evader_crash_rate"] + m["double_crash_rate"]
    assert rates == pytest.approx(1.0)
    assert "catch" in result.stdout and "env steps/s" in result.stdout


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--pursuer", "hover"], "is an evader heuristic"),
        (["--evader", "frpn"], "is a pursuer heuristic"),
        (["--pursuer", "nothing.ckpt"], "neither a heuristic"),
    ],
)
def test_eval_rejects_bad_policies(args, message):
    result = run_cli("eval", "--episodes", "2", *args)
    assert result.returncode == 2 and message in result.stderr


def test_eval_plot_writes_pngs(tmp_path):
    out = tmp_path / "plots"
    result = run_cli("eval", "--pursuer", "pp", "--evader", "hover", "--episodes", "20", "--plot", str(out),
                     "--plot-episodes", "2", "--quiet")
    assert result.returncode == 0, result.stderr
    names = sorted(p.name for p in out.iterdir())
    assert names == ["episode_00.png", "episode_01.png", "time_to_catch.png"]
    for p in out.iterdir():
        data = p.read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000  # a real, non-empty picture
