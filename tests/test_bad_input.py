"""Bad input and unusable output places: a clear message and a non-zero exit, never a traceback, and nothing lost.

`netcatch sim rollout` (its output, the command delay, out-of-range initial states, a trajectory that stops being
finite), `netcatch eval --json/--plot`, and the session log readers: `gs analyse` on a log with a corrupt stretch in
the middle, and `gs analyse` / `gs replay` on a log of the other arena.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import tempfile
import time
import typing
from pathlib import Path

import numpy as np
import pytest

from netcatch import params as params_mod
from netcatch.groundstation import analyse, messages
from netcatch.training import rollout

from .conftest import NETCATCH, REPO, run_cli

ROOT = os.geteuid() == 0


def as_unprivileged(command: list[str], home: Path) -> subprocess.CompletedProcess:
    """Run a command as a user without root's exemption from file permissions (nobody, when we are root)."""
    prefix = ["setpriv", "--reuid=65534", "--regid=65534", "--clear-groups"] if ROOT else []
    home.mkdir(exist_ok=True)
    home.chmod(0o777)
    env = {**os.environ, "HOME": str(home), "XDG_CACHE_HOME": str(home)}
    return subprocess.run([*prefix, *command], capture_output=True, text=True, env=env, cwd=REPO, timeout=300)


@pytest.fixture
def read_only_folder() -> typing.Iterator[Path]:
    """A folder nobody may write in, inside one everybody may enter (pytest's own tmp folders are root's alone)."""
    base = Path(tempfile.mkdtemp(prefix="netcatch-read-only-"))
    base.chmod(0o755)
    folder = base / "read_only"
    folder.mkdir()
    folder.chmod(0o555)
    yield folder
    shutil.rmtree(base)


# ----------------------------------------------------------------------------------------------
# netcatch sim rollout
# ----------------------------------------------------------------------------------------------


def rollout_inputs(tmp_path: Path, init: dict[str, typing.Any], steps: int = 20) -> tuple[Path, Path]:
    init_path, cmds_path = tmp_path / "init.json", tmp_path / "cmds.csv"
    init_path.write_text(json.dumps(init))
    rows = ["t,c,wx,wy,wz"] + [f"{k * 0.01:.2f},9.81,0,0,0" for k in range(steps)]
    cmds_path.write_text("\n".join(rows) + "\n")
    return init_path, cmds_path


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--delay-ms", "inf"], "--delay-ms inf: a delay is a finite number of milliseconds"),
        (["--delay-ms", "nan"], "--delay-ms nan: a delay is a finite number"),
        (["--delay-ms", "-1"], "--delay-ms -1: a delay is a finite number of milliseconds, 0 or more"),
        (["--delay-ms", "0.5"], "--delay-ms 0.5: not a whole number of the 1 ms inner steps (the delay line holds "
                                "whole steps; 0 or 1 ms would be)"),
        (["--delay-ms", "19.6"], "--delay-ms 19.6: not a whole number of the 1 ms inner steps (the delay line holds "
                                 "whole steps; 19 or 20 ms would be)"),
        (["--delay-ms", "41"], "outside [0, 40] ms (delay.max_command_delay_s)"),
    ],
)
def test_rollout_refuses_a_delay_the_line_cannot_hold(tmp_path, extra, message):
    init_path, cmds_path = rollout_inputs(tmp_path, {})
    out = tmp_path / "traj.csv"
    result = run_cli("sim", "rollout", "--init", str(init_path), "--commands", str(cmds_path), "--out", str(out),
                     *extra)
    assert result.returncode == 2 and "Traceback" not in result.stderr, result.stderr
    assert message in result.stderr, result.stderr
    assert not out.exists()


def test_rollout_accepts_whole_step_delays_exactly(tmp_path):
    """19 ms and 20 ms are whole steps and differ (nothing was rounded): the climb command reaches the motors 1 ms
    later."""
    init_path, cmds_path = rollout_inputs(tmp_path, {})
    cmds_path.write_text("t,c,wx,wy,wz\n" + "".join(f"{k * 0.01:.2f},15,0,0,0\n" for k in range(5)))
    z = {}
    for delay in ("19", "20"):
        out = tmp_path / f"traj_{delay}.csv"
        result = run_cli("sim", "rollout", "--init", str(init_path), "--commands", str(cmds_path), "--out", str(out),
                         "--delay-ms", delay)
        assert result.returncode == 0, result.stderr
        z[delay] = np.loadtxt(out, delimiter=",", skiprows=1)[:, 3]
    assert z["19"][-1] > z["20"][-1] > 0.0


@pytest.mark.parametrize(
    ("init", "message"),
    [
        ({"w": [1e6, 0, 0]}, "body rate |w| = 1e+06 rad/s is beyond what the vehicle can reach"),
        ({"w": [0, 0, 40.0]}, "body rate |w| = 40 rad/s is beyond"),
        ({"v": [100.0, 0, 0]}, "speed |v| = 100 m/s is beyond what the vehicle can reach "
                               "(firmware.velocity_limit_m_s = 30 m/s)"),
        ({"p": [0, 0, 1e4]}, "position 'p' is 10000 m from the origin, beyond firmware.position_limit_m = 50 m"),
        ({"motors": [1e5, 1500, 1500, 1500]}, "motor speeds [100000.0, 1500.0, 1500.0, 1500.0] rad/s outside "
                                              "[150, 4400] rad/s"),
    ],
)
@pytest.mark.parametrize("engine", ["jax", "c"])
def test_rollout_refuses_an_initial_state_the_vehicle_cannot_be_in(tmp_path, init, message, engine):
    init_path, cmds_path = rollout_inputs(tmp_path, init)
    out = tmp_path / "traj.csv"
    out.write_text("an earlier result\n")
    result = run_cli("sim", "rollout", "--init", str(init_path), "--commands", str(cmds_path), "--out", str(out),
                     "--engine", engine)
    assert result.returncode == 2 and "Traceback" not in result.stderr, result.stderr
    assert message in result.stderr, result.stderr
    assert out.read_text() == "an earlier result\n"


def test_rollout_accepts_a_fast_tumble_within_the_gyro_range(tmp_path):
    """30 rad/s (1,720 deg/s, within a flight controller's gyro range) is flown, and stays finite."""
    init_path, cmds_path = rollout_inputs(tmp_path, {"w": [30.0, 0, 0], "v": [25.0, 0, 0]})
    out = tmp_path / "traj.csv"
    result = run_cli("sim", "rollout", "--init", str(init_path), "--commands", str(cmds_path), "--out", str(out))
    assert result.returncode == 0, result.stderr
    traj = np.loadtxt(out, delimiter=",", skiprows=1)
    assert np.all(np.isfinite(traj)) and traj[0, 11] == 30.0


def test_rollout_stops_at_a_non_finite_trajectory_and_says_when(tmp_path, monkeypatch, capsys):
    """A trajectory that becomes NaN is not written (an earlier file stays) and the exit status says it failed,
    naming the time of the first non-finite state. (The model itself stays finite over the range the initial
    state may take; a stand-in model diverges at step 7.)"""
    init_path, cmds_path = rollout_inputs(tmp_path, {})
    out = tmp_path / "traj.csv"
    out.write_text("an earlier result\n")
    real = rollout.rollout

    def diverging(*args: typing.Any) -> np.ndarray:
        traj = real(*args)
        traj[7:, 12] = np.nan
        return traj

    monkeypatch.setattr(rollout, "rollout", diverging)
    code = rollout.main(["--init", str(init_path), "--commands", str(cmds_path), "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 1
    assert "state became non-finite at t = 0.070 s (step 7; finite up to t = 0.060 s)" in err, err
    assert out.read_text() == "an earlier result\n"
    assert rollout.first_non_finite(np.zeros((3, 18))) is None


def test_rollout_refuses_output_it_cannot_write_before_running(tmp_path, read_only_folder):
    init_path, cmds_path = rollout_inputs(tmp_path, {})
    base = ["sim", "rollout", "--init", str(init_path), "--commands", str(cmds_path)]
    result = run_cli(*base, "--out", str(tmp_path))
    assert result.returncode == 2 and "Traceback" not in result.stderr
    assert f"--out {tmp_path}: is a folder; give the name of a file to write" in result.stderr
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    result = run_cli(*base, "--out", str(fifo))
    assert result.returncode == 2 and "exists and is not a regular file (it is left alone)" in result.stderr
    assert fifo.is_fifo()
    (tmp_path / "afile").write_text("x")
    result = run_cli(*base, "--out", str(tmp_path / "afile" / "traj.csv"))
    assert result.returncode == 2 and f"{tmp_path / 'afile'} is a file, not a folder" in result.stderr
    locked = read_only_folder
    result = as_unprivileged([*NETCATCH, *base, "--out", str(locked / "traj.csv")], locked.parent / "home")
    assert result.returncode == 2 and "Traceback" not in result.stderr, result.stderr
    assert f"cannot write in {locked} (no write permission, or a read-only file system)" in result.stderr
    assert list(locked.iterdir()) == []
    if ROOT:  # pytest's tmp folder is root's alone: a place nobody may even enter
        hidden = as_unprivileged([*NETCATCH, *base, "--out", str(tmp_path / "traj.csv")], locked.parent / "home")
        assert hidden.returncode == 2 and "Traceback" not in hidden.stderr, hidden.stderr
        assert f"--out {tmp_path / 'traj.csv'}: cannot reach it (Permission denied)" in hidden.stderr


# ----------------------------------------------------------------------------------------------
# netcatch eval --json / --plot
# ----------------------------------------------------------------------------------------------


def test_eval_refuses_unusable_json_and_plot_paths_before_the_episodes(tmp_path):
    base = ["eval", "--episodes", "5000", "--quiet"]  # minutes of work if it ran first
    t0 = time.perf_counter()
    result = run_cli(*base, "--json", str(tmp_path))
    assert result.returncode == 2 and "Traceback" not in result.stderr, result.stderr
    assert f"--json {tmp_path}: is a folder; give the name of a file to write" in result.stderr
    (tmp_path / "afile").write_text("keep")
    result = run_cli(*base, "--plot", str(tmp_path / "afile"))
    assert result.returncode == 2 and "--plot" in result.stderr and "is a file; give a folder" in result.stderr
    assert (tmp_path / "afile").read_text() == "keep"
    assert time.perf_counter() - t0 < 60  # refused up front, not after 5,000 episodes each
    result = run_cli("eval", "--episodes", "2", "--quiet", "--json", str(tmp_path / "m.json"))
    assert result.returncode == 0 and json.loads((tmp_path / "m.json").read_text())["episodes"] == 2


def test_eval_refuses_a_read_only_folder(read_only_folder):
    locked = read_only_folder
    result = as_unprivileged([*NETCATCH, "eval", "--episodes", "2", "--quiet", "--json", str(locked / "m.json")],
                             locked.parent / "home")
    assert result.returncode == 2 and "Traceback" not in result.stderr, result.stderr
    assert f"--json {locked / 'm.json'}: cannot write in {locked}" in result.stderr


# ----------------------------------------------------------------------------------------------
# Session logs: corruption in the middle, and the arena
# ----------------------------------------------------------------------------------------------


def message(channel: str, **fields: typing.Any) -> typing.Any:
    msg = messages.message_type(channel)()
    for key, value in fields.items():
        setattr(msg, key, value)
    return msg


def synthetic_log(path: Path, spawns: np.ndarray, session_start: str = "2 episodes", heartbeats: int = 600) -> None:
    """A session log with what analyse and replay read: the supervisor's events and resets, heartbeats at 10 Hz per
    process, and the flight computer's active steps (NC_POLICY_IO) of each episode."""
    import lcm

    log = lcm.EventLog(str(path), "w", overwrite=True)
    t, seqs = 1_000_000, {"ev": 0, "hb": 0, "io": 0}

    def put(channel: str, msg: typing.Any) -> None:
        log.write_event(msg.utime, channel, msg.encode())

    def event(episode: int, kind: str, detail: str = "", value: float = 0.0) -> None:
        seqs["ev"] += 1
        put("NC_SUPERVISOR_EVENT", message("NC_SUPERVISOR_EVENT", utime=t, seq=seqs["ev"], episode=episode, kind=kind,
                                           detail=detail, value=value))

    event(-1, "session_start", session_start)
    per_episode = heartbeats // len(spawns)
    for k, (pursuer, evader) in enumerate(spawns.tolist()):
        put("NC_EPISODE", message("NC_EPISODE", utime=t, seq=k, episode=k, pursuer_spawn=pursuer, evader_spawn=evader))
        event(k, "reset", json.dumps({"pursuer_spawn": pursuer, "evader_spawn": evader}))
        event(k, "run")
        for _ in range(per_episode):
            t += 10_000
            seqs["hb"] += 1
            put("NC_HEARTBEAT", message("NC_HEARTBEAT", utime=t, seq=seqs["hb"], process="vehicle", pid=1,
                                        detail="ok"))
            seqs["io"] += 1
            put("NC_POLICY_IO", message("NC_POLICY_IO", utime=t, seq=seqs["io"], input_utime=t - 3000,
                                        sent_utime=t - 1000, state=[0.0] * 6 + [1.0, 0, 0, 0] + [1.0] * 6,
                                        command=[9.81, 0.0, 0.0, 0.0], motors_enabled=True, mode=1))
        event(k, "catch", "caught", 1.5)
    event(-1, "session_done", "{}")
    log.close()


def spawns_of(p: params_mod.Params, arena: str, episodes: int = 2) -> np.ndarray:
    from netcatch.sim_c import sil

    return sil.spawns(p, arena, episodes, 0)


def event_offsets(path: Path) -> list[int]:
    data, out = path.read_bytes(), []
    pos = 0
    while (pos := data.find(analyse.LCM_SYNC, pos)) != -1:
        out.append(pos)
        pos += 1
    return out


@pytest.mark.parametrize("where", ["header", "two_events", "payload"])
def test_analyse_skips_a_corrupt_stretch_in_the_middle_and_reads_the_rest(params, tmp_path, where):
    """32 bytes overwritten in the middle of a log, over an event's header or across the end of one event and the
    header of the next: the damaged events are skipped, counted and reported, every other event is analysed, and
    the note does not call the log truncated. Inside a payload (LCM logs carry no checksum) the one event decodes
    or is dropped as malformed, and nothing else is lost."""
    log = tmp_path / "session.lcmlog"
    synthetic_log(log, spawns_of(params, "small"))
    clean, _, clean_note = analyse.read_log(log)
    assert clean_note == ""
    offsets = event_offsets(log)
    middle = offsets[len(offsets) // 2]
    at = {"header": middle + 2, "payload": middle + 60, "two_events": offsets[len(offsets) // 2 + 1] - 16}[where]
    data = bytearray(log.read_bytes())
    data[at:at + 32] = bytes(range(200, 232))
    damaged = tmp_path / "damaged.lcmlog"
    damaged.write_bytes(bytes(data))
    by_channel, _, integrity = analyse.read_log_detail(damaged)
    kept = sum(len(v) for v in by_channel.values())
    total = sum(len(v) for v in clean.values())
    assert integrity.truncated_bytes == 0
    assert kept + integrity.events_lost + integrity.malformed_messages == total, (kept, total, integrity)
    if where == "payload":
        assert not integrity.corrupt_stretches and total - 1 <= kept
    else:
        # Exactly the one damaged event's bytes, not the rest of the log.
        lost = len(offsets) // 2 + (where == "two_events")
        assert integrity.corrupt_stretches == [{"offset": offsets[lost], "bytes": offsets[lost + 1] - offsets[lost],
                                                "events_lost": 1}], integrity
    out = tmp_path / "analysed"
    result = run_cli("gs", "analyse", str(damaged), "--out", str(out), "--no-render")
    assert result.returncode == 0, result.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert "truncated" not in summary["note"]
    if where != "payload":
        assert "1 corrupt stretch(es) of the log skipped" in summary["note"] and "1 events lost" in summary["note"]
    assert [e.get("outcome") for e in summary["episodes"]] == ["catch", "catch"]
    assert summary["log_integrity"]["events_lost"] == integrity.events_lost
    heartbeats = summary["channels"]["NC_HEARTBEAT"]["messages"]
    assert heartbeats >= len(clean["NC_HEARTBEAT"]) - 1


def test_analyse_still_reports_a_truncated_end_and_refuses_a_non_log(params, tmp_path):
    log = tmp_path / "session.lcmlog"
    synthetic_log(log, spawns_of(params, "small"), heartbeats=100)
    data = log.read_bytes()
    cut = tmp_path / "cut.lcmlog"
    cut.write_bytes(data[:event_offsets(log)[-3] + 7])
    _, _, integrity = analyse.read_log_detail(cut)
    assert integrity.truncated_bytes == 7 and not integrity.corrupt_stretches
    assert "the log is truncated: 7 bytes" in integrity.note()
    junk = tmp_path / "junk.lcmlog"
    junk.write_bytes(bytes(range(256)) * 40)
    result = run_cli("gs", "analyse", str(junk), "--no-render")
    assert result.returncode == 1 and "Traceback" not in result.stderr
    assert "not an LCM log (no whole event in its 10240 bytes)" in result.stderr


def test_analyse_detects_the_arena_and_refuses_a_mismatch(params, tmp_path):
    """A large-arena log: gs analyse finds the arena from the spawns and refuses --arena small; the supervisor's
    session_start naming the arena is used first where it does."""
    log = tmp_path / "large.lcmlog"
    synthetic_log(log, spawns_of(params, "large"), heartbeats=40)
    by_channel, _, _ = analyse.read_log(log)
    assert analyse.log_arena(by_channel, params)[0] == "large"
    result = run_cli("gs", "analyse", str(log), "--arena", "small", "--no-render", "--out", str(tmp_path / "a"))
    assert result.returncode == 1 and "Traceback" not in result.stderr
    assert "flown in the large arena (the spawns of its 2 episode(s) lie in that arena's spawn volumes only), " \
           "not small: drop --arena or pass --arena large" in result.stderr
    assert not (tmp_path / "a" / "summary.json").exists()
    result = run_cli("gs", "analyse", str(log), "--no-render", "--out", str(tmp_path / "b"))
    assert result.returncode == 0, result.stderr
    assert json.loads((tmp_path / "b" / "summary.json").read_text())["arena"] == "large"
    small = tmp_path / "small.lcmlog"
    synthetic_log(small, spawns_of(params, "small"), heartbeats=40)
    assert analyse.log_arena(analyse.read_log(small)[0], params)[0] == "small"
    named = tmp_path / "named.lcmlog"  # the supervisor says so: that wins over the spawns
    synthetic_log(named, spawns_of(params, "small"), session_start='{"episodes": 2, "arena": "large"}', heartbeats=40)
    arena, how = analyse.log_arena(analyse.read_log(named)[0], params)
    assert (arena, how) == ("large", "named by the supervisor's session_start event")


def test_replay_refuses_an_arena_mismatch(params, tmp_path):
    """gs replay of a large-arena log: --arena small is refused, and so is a pursuer exported for the small arena
    (both before any library is built)."""
    log = tmp_path / "large.lcmlog"
    synthetic_log(log, spawns_of(params, "large"), heartbeats=40)
    result = run_cli("gs", "replay", str(log), "--arena", "small")
    assert result.returncode == 1 and "Traceback" not in result.stderr
    assert "flown in the large arena" in result.stderr and "not small" in result.stderr
    small_export = REPO / "build" / "export" / "float"
    if not (small_export / "manifest.json").exists():
        pytest.skip("needs `make firmware` (build/export/float)")
    result = run_cli("gs", "replay", str(log), "--pursuer", str(small_export))
    assert result.returncode == 1 and "Traceback" not in result.stderr
    assert "exports the pursuer of the small arena, not the pursuer of large" in result.stderr, result.stderr
    assert "the log was flown in the large arena" in result.stderr


def test_replay_of_a_log_copy_with_a_corrupt_stretch_still_finds_the_steps(params, tmp_path):
    log = tmp_path / "small.lcmlog"
    synthetic_log(log, spawns_of(params, "small"), heartbeats=100)
    data = bytearray(log.read_bytes())
    middle = event_offsets(log)[len(event_offsets(log)) // 2]
    data[middle:middle + 32] = b"\xff" * 32
    damaged = tmp_path / "damaged.lcmlog"
    damaged.write_bytes(bytes(data))
    by_channel, _, note = analyse.read_log(damaged)
    assert len(by_channel["NC_POLICY_IO"]) >= 99 and "corrupt stretch" in note
