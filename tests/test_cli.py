"""The `netcatch` command line: rollout, bench, demo, --help, and clear errors on bad input."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from netcatch.training import rollout
from tests.conftest import run_cli


def write_inputs(tmp_path: Path, init: dict, commands: np.ndarray) -> tuple[Path, Path]:
    init_path, cmds_path = tmp_path / "INIT.json", tmp_path / "CMDS.csv"
    init_path.write_text(json.dumps(init))
    t = np.arange(len(commands)) * 0.01
    rows = ["t,c,wx,wy,wz"] + [",".join(f"{x:.17g}" for x in (ti, *cmd)) for ti, cmd in zip(t, commands, strict=True)]
    cmds_path.write_text("\n".join(rows) + "\n")
    return init_path, cmds_path


def read_traj(path: Path) -> tuple[list[str], np.ndarray]:
    with path.open() as fh:
        reader = csv.reader(fh)
        header = next(reader)
        return header, np.asarray([[float(x) for x in row] for row in reader])


def aggressive(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.column_stack([rng.uniform(2.0, 25.0, n), rng.uniform(-6, 6, (n, 2)), rng.uniform(-4, 4, n)])


@pytest.mark.parametrize(
    "command",
    [[], ["sim", "rollout"], ["bench", "sim"], ["demo"], ["params"], ["params", "header"], ["eval"], ["table"],
     ["train"], ["plot"], ["diagnose"], ["diagnose", "step"], ["population"], ["exploit"], ["pair"], ["bench", "train"],
     ["export"], ["sil"], ["sim", "rmse"], ["bench", "policy"], ["bench", "sil"], ["gs", "run"], ["gs", "analyse"],
     ["gs", "replay"], ["bench", "gs"]],
)
def test_every_subcommand_has_help(command):
    result = run_cli(*command, "--help")
    assert result.returncode == 0, result.stderr
    assert "usage" in result.stdout.lower()


def test_unknown_command_is_an_error():
    result = run_cli("fly", "away")
    assert result.returncode == 2 and "unknown command" in result.stderr


def test_rollout_writes_the_documented_csv(tmp_path):
    init = {"p": [1.0, 2.0, 3.0], "v": [0.5, 0.0, 0.0]}
    init_path, cmds_path = write_inputs(tmp_path, init, np.tile([9.81, 0.0, 0.0, 0.0], (50, 1)))
    out = tmp_path / "TRAJ.csv"
    result = run_cli("sim", "rollout", "--init", str(init_path), "--commands", str(cmds_path), "--out", str(out),
                     "--delay-ms", "0")
    assert result.returncode == 0, result.stderr
    header, traj = read_traj(out)
    assert tuple(header) == rollout.TRAJ_COLUMNS
    assert traj.shape == (51, 18)
    np.testing.assert_allclose(traj[:, 0], np.arange(51) * 0.01, atol=1e-12)
    np.testing.assert_allclose(traj[0, 1:7], [1, 2, 3, 0.5, 0, 0], atol=1e-7)
    np.testing.assert_allclose(traj[0, 7:11], [1, 0, 0, 0])  # omitted fields default to hover
    np.testing.assert_allclose(traj[0, 14:], [1566.046] * 4, rtol=1e-6)
    # Coasting forward at hover thrust: x advances, slowed slightly by drag.
    assert 1.0 + 0.5 * 0.5 * 0.99 < traj[-1, 1] < 1.0 + 0.5 * 0.5


def test_rollout_delay_flag_changes_the_response(tmp_path):
    cmds = np.tile([9.81, 0.0, 0.0, 0.0], (10, 1))
    cmds[0:, 0] = 20.0
    init_path, cmds_path = write_inputs(tmp_path, {}, cmds)
    z = {}
    for delay in ("0", "30"):
        out = tmp_path / f"traj_{delay}.csv"
        assert run_cli("sim", "rollout", "--init", str(init_path), "--commands", str(cmds_path), "--out", str(out),
                       "--delay-ms", delay).returncode == 0
        z[delay] = read_traj(out)[1][:, 3]
    assert z["0"][-1] > z["30"][-1] > 0.0
    assert abs(z["30"][3]) < 1e-6  # nothing has reached the motors after 30 ms


def test_float32_and_float64_agree(tmp_path):
    init_path, cmds_path = write_inputs(tmp_path, {"p": [0.0, 0.0, 10.0]}, aggressive(200))
    outs = {}
    for flag in ([], ["--float64"]):
        out = tmp_path / f"traj{len(flag)}.csv"
        result = run_cli("sim", "rollout", "--init", str(init_path), "--commands", str(cmds_path), "--out", str(out),
                         *flag)
        assert result.returncode == 0, result.stderr
        outs[len(flag)] = read_traj(out)[1]
    f32, f64 = outs[0], outs[1]
    # Stated tolerance over 2 s of aggressive commands: 2e-4 m and 2e-4 m/s (measured 3.1e-5 m, 4.7e-5 m/s;
    # over 10 s the gap grows to 2e-3 m as float32 rounding compounds, see docs/benchmarks.md).
    pos_err = np.abs(f32[:, 1:4] - f64[:, 1:4]).max()
    vel_err = np.abs(f32[:, 4:7] - f64[:, 4:7]).max()
    assert pos_err < 2e-4 and vel_err < 2e-4, (pos_err, vel_err)
    assert pos_err > 0.0  # they really are two precisions
    assert np.abs(f64[:, 1:4] - f64[0, 1:4]).max() > 1.0  # and the flight really went somewhere


@pytest.mark.parametrize(
    ("init", "cmds_text", "message"),
    [
        ({"p": [0, 0]}, None, "field 'p' must be a list of 3 finite numbers"),
        ({"pos": [0, 0, 0]}, None, "unknown field"),
        ({"q": [1, 1, 0, 0]}, None, "quaternion 'q' has norm"),
        ({}, "t,c,wx,wy\n0,9.81,0,0\n", "first line must be the header"),
        ({}, "t,c,wx,wy,wz\n0,9.81,0,0,nan\n", "non-finite"),
        ({}, "t,c,wx,wy,wz\n0,9.81,0,0,0\n0.02,9.81,0,0,0\n", "must be at t = 0.010"),
        ({}, "t,c,wx,wy,wz\n0,9.81,0,zero,0\n", "not a number"),
        ({}, "t,c,wx,wy,wz\n", "no command rows"),
    ],
)
def test_rollout_rejects_bad_input_clearly(tmp_path, init, cmds_text, message):
    init_path, cmds_path = write_inputs(tmp_path, init, np.tile([9.81, 0, 0, 0], (3, 1)))
    if cmds_text is not None:
        cmds_path.write_text(cmds_text)
    out = tmp_path / "TRAJ.csv"
    result = run_cli("sim", "rollout", "--init", str(init_path), "--commands", str(cmds_path), "--out", str(out))
    assert result.returncode == 2
    assert message in result.stderr
    assert not out.exists()


def test_rollout_rejects_a_delay_beyond_the_line(tmp_path):
    init_path, cmds_path = write_inputs(tmp_path, {}, np.tile([9.81, 0, 0, 0], (3, 1)))
    result = run_cli("sim", "rollout", "--init", str(init_path), "--commands", str(cmds_path),
                     "--out", str(tmp_path / "o.csv"), "--delay-ms", "80")
    assert result.returncode == 2 and "max_command_delay_s" in result.stderr


def test_bench_runs_and_reports_the_machine(tmp_path):
    out = tmp_path / "bench.json"
    result = run_cli("bench", "sim", "--envs", "1", "8", "--steps", "2", "--repeats", "1", "--json", str(out))
    assert result.returncode == 0, result.stderr
    assert "machine:" in result.stdout and "two-drone steps/s" in result.stdout
    data = json.loads(out.read_text())
    assert [r["envs"] for r in data["results"]] == [1, 8]
    assert all(r["two_drone_steps_per_s"] > 0 for r in data["results"])
    assert data["flops_per_inner_step"] > 100 and data["machine"]["cores"] >= 1


def test_demo_flies_the_waypoints():
    result = run_cli("demo", "--hold-s", "2.5")
    assert result.returncode == 0, result.stderr
    final_errors_mm = [float(line.split()[-1]) for line in result.stdout.splitlines()
                       if line.strip()[:1].isdigit()]
    assert len(final_errors_mm) == 5
    assert max(final_errors_mm) < 20.0


def test_python_m_netcatch_works():
    result = run_cli("params", "check")
    assert result.returncode == 0 and result.stdout.startswith("ok: fingerprint")
