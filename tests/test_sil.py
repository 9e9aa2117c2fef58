"""Closed loop: the firmware policy flying the C simulator (netcatch sil) against the JAX evaluator, episode
by episode; the C task logic and heuristics; the next-state RMSE tool on C-vs-JAX trajectories."""

from __future__ import annotations

import json
import subprocess

import numpy as np
import pytest

from netcatch import policy_specs
from netcatch.sim_c import sil
from netcatch.training import evaluate, stats

from .conftest import REPO, run_cli

EXPORT_FLOAT = REPO / "build" / "export" / "float"


@pytest.fixture(scope="module")
def built() -> None:
    subprocess.run(["make", "-s", "firmware", "sim_c"], cwd=REPO, check=True, capture_output=True, timeout=900)


def jax_outcomes(params, pursuer, evader, episodes, seed=0):
    pol_p = policy_specs.load_policy(pursuer, "pursuer", params, "small")
    pol_e = policy_specs.load_policy(evader, "evader", params, "small")
    return evaluate.run_episodes(params, "small", pol_p, pol_e, episodes, seed, 500)


@pytest.mark.parametrize(("pursuer", "evader"), [(str(EXPORT_FLOAT), "hover"), ("pp", "apf")])
def test_sil_matches_the_jax_evaluator_episode_by_episode(built, params, pursuer, evader):
    episodes = 1000
    c_reasons, c_steps, _, _ = sil.run(params, "small", pursuer, evader, episodes, seed=0)
    j_reasons, j_steps = jax_outcomes(params, pursuer, evader, episodes)
    same = np.mean(c_reasons == j_reasons)
    print(f"{pursuer} vs {evader}: same outcome in {100 * same:.1f} % of {episodes} episodes")
    assert same >= 0.99
    c, j = (stats.summarise(r, s, params.dt_env_s, params.task.episode_s) for r, s in
            ((c_reasons, c_steps), (j_reasons, j_steps)))
    lo, hi = j["catch_rate_ci95"]
    assert lo <= c["catch_rate"] <= hi


def test_sil_cli_writes_eval_schema_and_trajectories(built, tmp_path):
    out = run_cli("sil", "--pursuer", str(EXPORT_FLOAT), "--evader", "apf", "--episodes", "20", "--json",
                  str(tmp_path / "m.json"), "--trajectories", str(tmp_path / "traj"), "--trajectory-episodes", "3")
    assert out.returncode == 0, out.stderr
    metrics = json.loads((tmp_path / "m.json").read_text())
    ev = run_cli("eval", "--pursuer", "pp", "--evader", "apf", "--episodes", "5", "--quiet", "--json",
                 str(tmp_path / "e.json"))
    assert ev.returncode == 0
    schema = set(json.loads((tmp_path / "e.json").read_text()))
    assert schema - {"versions"} <= set(metrics) and metrics["engine"] == "c-sil" and metrics["episodes"] == 20
    files = sorted((tmp_path / "traj").glob("episode_*.csv"))
    assert len(files) == 3
    first = np.loadtxt(files[0], delimiter=",", skiprows=1)
    assert first.shape[1] == 43 and np.all(np.isfinite(first))


def test_sil_rejects_bad_requests(built, tmp_path):
    out = run_cli("sil", "--pursuer", str(tmp_path), "--evader", "hover", "--episodes", "2")
    assert out.returncode == 2 and "not an export folder" in out.stderr
    out = run_cli("sil", "--pursuer", "pp", "--evader", "pp", "--episodes", "2")
    assert out.returncode == 2 and "evaders hover, apf or an export folder" in out.stderr
    out = run_cli("sil", "--pursuer", "pp", "--evader", str(EXPORT_FLOAT), "--episodes", "2")
    assert out.returncode == 2 and "not the evader" in out.stderr


def test_sil_with_an_exported_evader_matches_jax(built, params, tmp_path):
    """The learned evader exported as C and flown in the SIL against the firmware pursuer and against PP."""
    from netcatch.export import exporter

    evader_dir = tmp_path / "evader"
    exporter.export(REPO / "policies" / "small.ckpt", "float", evader_dir, params, role="evader",
                    calibration_episodes=4)
    for pursuer in (str(EXPORT_FLOAT), "pp"):
        c_reasons, _, _, _ = sil.run(params, "small", pursuer, str(evader_dir), 300, seed=3)
        j_reasons, _ = jax_outcomes(params, pursuer, str(evader_dir), 300, seed=3)
        same = np.mean(c_reasons == j_reasons)
        print(f"{pursuer} vs exported evader: same outcome in {100 * same:.1f} %")
        assert same >= 0.98


def test_next_state_rmse_of_c_against_jax_is_zero(built, params):
    """The sim-to-real tool (interception.md section 8) on SIL trajectories predicted by the JAX model."""
    from netcatch.sim_c import rmse

    _, _, trajs, _ = sil.run(params, "small", "pp", "apf", 3, seed=1, trajectory_episodes=3)
    logs = [rmse.log_from_sil(t, "pursuer") for t in trajs]
    result = rmse.next_state_rmse(params, logs)
    print(result)
    assert result["samples"] > 100
    for key in ("position_xy_m", "position_z_m", "velocity_xy_m_s", "velocity_z_m_s"):
        assert result[key] < 1e-4, (key, result)
    # Not vacuous: a wrong model (no drag) gives a clearly non-zero error on the same log.
    wrong = rmse.next_state_rmse(params.replace(vehicle__drag_coeff=0.0), logs)
    assert wrong["velocity_xy_m_s"] > 10 * result["velocity_xy_m_s"]
