"""Fault injection end to end (the reliability issue): short sessions run by `netcatch gs run --inject FAULT@1.0`
inside their private network namespace; the reaction and its timing are read back from the session's log
(analyse.fault_reactions) and, above all, its physical outcome from the vehicle's true state (landing.landings):
level (tilt < 10 deg) within 0.5 s, touchdown at <= 1 m/s, motors off only on the ground; which state the
firmware and the supervisor reached, and that nothing re-armed on its own or cut the motors unasked."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import textwrap
import typing
from pathlib import Path

import pytest

from netcatch import params as params_mod

from . import realtime

REPO = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.skipif(shutil.which("unshare") is None or os.geteuid() != 0,
                                reason="needs root and unshare for the private network namespace")


@pytest.fixture(scope="module")
def built():
    subprocess.run(["make", "-s", "lcm", "sim_c", "firmware", "groundstation"], cwd=REPO, check=True,
                   capture_output=True, timeout=1800)


def session(tmp_path: Path, fault: str, check: typing.Callable[[dict], None], episodes: int = 1, faults: int = 1,
            name: str | None = None, evader: str = "learned") -> dict:
    """The session flown and `check`ed (flown again when the machine's stall aborted an episode, tests/realtime.py);
    every injection must have happened."""

    def fly(attempt: int) -> dict:
        out = tmp_path / f"{name or fault.split('@')[0]}{'' if attempt == 0 else f'-{attempt + 1}'}"
        injections = [a for f in fault.split(",") for a in ("--inject", f if "@" in f else f"{f}@1.0")]
        result = subprocess.run([sys.executable, "-m", "netcatch.cli", "gs", "run", "--episodes", str(episodes),
                                 "--evader", evader, *injections, "--no-render", "--out", str(out)],
                                cwd=REPO, capture_output=True, text=True, timeout=600)
        print(result.stdout[-2000:])
        assert (out / "summary.json").exists(), result.stdout[-3000:] + result.stderr[-3000:]
        summary = json.loads((out / "summary.json").read_text())
        print(fault, summary["faults"], summary["landings"])
        return summary

    def checked(summary: dict) -> None:
        assert len(summary["faults"]) == faults, summary["faults"]
        check(summary)

    return realtime.judge_flights(fly, checked, f"session with {fault}")


def assert_landed_safely(summary: dict, fault: str) -> dict:
    """The fault's failsafe landing, judged from the vehicle's true state."""
    rows = [r for r in summary["landings"] if r["fault"] == fault]
    assert len(rows) == 1, summary["landings"]
    row = rows[0]
    assert row["level_after_s"] is not None and row["level_after_s"] <= 0.5, row
    assert row["max_tilt_after_0_5_s_deg"] is None or row["max_tilt_after_0_5_s_deg"] < 10.0, row
    assert "touchdown_vertical_m_s" in row and row["touchdown_vertical_m_s"] <= 1.0, row
    assert not row["motors_off_in_air"] and row["ok"], row
    return row


def kinds(summary: dict) -> list[str]:
    return [e["kind"] for e in summary["events"]]


def test_link_loss_fails_safe_within_three_periods_and_needs_a_new_arm(built, tmp_path):
    p = params_mod.load()

    def check(s: dict) -> None:
        f = s["faults"][0]
        assert f["failsafe_after_periods"] <= p.firmware.stale_input_periods
        assert f["alarm_ms"] is not None  # the ground side raised the alarm
        assert f["active_again_only_after_arm"] is True
        first, second = s["episodes"]
        assert first["outcome"] == "aborted" and "failsafe" in first["detail"]
        assert second["outcome"] != "aborted"  # the explicit re-arm of the next episode flew again
        order = kinds(s)
        assert order.index("alarm") < order.index("land") < order.index("landed")
        row = assert_landed_safely(s, "link-drop")
        assert row["reason"] == "flight computer FAILSAFE_LAND"

    session(tmp_path, "link-drop", check, episodes=2)


def test_mocap_loss_evader_and_estimator_deaths_each_land_safely_and_the_session_goes_on(built, tmp_path):
    """One episode each: a 200 ms mocap outage, the evader SIGKILLed, the estimator SIGKILLed; the dead processes
    are restarted, so the episodes after them fly. No death fires the kill switch. (Against the hovering evader,
    injected 0.5 s in, so that no catch comes first; an episode that ends before passes its injection on to the
    next one: five episodes for three faults.)"""
    p = params_mod.load()

    def check(s: dict) -> None:
        by_fault = {f["fault"]: f for f in s["faults"]}
        f = by_fault["mocap-dropout"]
        assert f["coasted_estimates"] >= 1  # the estimator coasted before giving up
        # declared invalid (and the supervisor aborted) before the 200 ms outage ended; the firmware failed safe once
        # fc_link stopped sending coasted estimates (flight_coast_max_s, then the stale-input periods)
        assert f["estimate_invalid_ms"] is not None and f["estimate_invalid_ms"] < 200.0
        assert f["abort_ms"] is not None and f["abort_ms"] < 200.0
        stale_s = p.firmware.stale_input_periods * p.firmware.control_period_s
        assert f["failsafe_ms"] is not None and f["failsafe_ms"] < 1000.0 * (p.groundstation.flight_coast_max_s
                                                                              + stale_s) + 30.0
        assert f["land_ms"] >= p.groundstation.hold_s * 1000.0 - 50.0  # held first, then landed
        assert by_fault["kill-evader"]["aborted_ms"] is not None
        for fault in ("mocap-dropout", "kill-evader", "kill-estimator"):
            assert_landed_safely(s, fault)
        faulted = {f["episode"] for f in s["faults"]}
        outcomes = {e["episode"]: e["outcome"] for e in s["episodes"]}
        assert len(outcomes) == 5 and all(outcomes[k] == "aborted" for k in faulted), s["episodes"]
        evader_death = by_fault["kill-evader"]["episode"]
        assert any(o != "aborted" for k, o in outcomes.items() if k > evader_death), s["episodes"]  # flew again
        assert "kill" not in kinds(s)
        assert {d["name"] for d in s["deaths"]} == {"evader", "estimator"}
        assert all(d["restarted"] for d in s["deaths"])
        exits = {name: pr["exit_code"] for name, pr in s["processes"]["processes"].items()}
        assert set(exits.values()) == {0}, exits  # the restarted ones too, at the end
        assert s["processes"]["failure"] == ""

    session(tmp_path, "mocap-dropout@0.5,kill-evader@0.5,kill-estimator@0.5", check, episodes=5, faults=3,
            name="three", evader="hover")


def test_a_dead_flight_computer_lands_on_the_boards_rx_loss_failsafe(built, tmp_path):
    """The firmware SIGKILLed in flight: no kill switch, no frozen last command; the airframe's board sees its
    commands stop and lands by itself; the session ends after the landing and says why. The session folder given
    is an earlier session's: it is replaced."""
    out = tmp_path / "kill-firmware"
    (out / "processes").mkdir(parents=True)
    (out / "spawns.json").write_text("[]")

    def check(s: dict) -> None:
        row = assert_landed_safely(s, "kill-firmware")
        assert row["reason"] == "RX loss"
        assert "kill" not in kinds(s) and "landed" in kinds(s)
        assert [e["outcome"] for e in s["episodes"]] == ["aborted"]  # the second is not flown: nothing to fly it
        assert [d["name"] for d in s["deaths"]] == ["firmware"] and not s["deaths"][0]["restarted"]
        assert "firmware died" in s["processes"]["failure"] and "kill switch" not in s["processes"]["failure"]

    session(tmp_path, "kill-firmware", check, episodes=2)


def test_kill_switch_cuts_the_motors_and_stays_killed(built, tmp_path):
    def check(s: dict) -> None:
        f = s["faults"][0]
        # the next command after the request (one more may already be in flight when the switch is hit)
        assert f["periods_to_motors_off"] is not None and f["periods_to_motors_off"] <= 2
        assert f["armed_again"] is False
        assert kinds(s)[-1] == "session_done" and "kill" in kinds(s)

    session(tmp_path, "kill-switch", check)


def test_repeated_link_losses_all_fail_safe_and_wait_for_a_rearm(built):
    """The short form of `make stress` (1,000 injections): 20 link losses of 100 ms against the firmware process."""
    from netcatch.groundstation import stress_link

    result = stress_link.run(20, "float", 0.1)
    print("link-loss stress:", result)
    assert result["violation_count"] == 0, result["violations"]
    assert result["failsafe_periods_max"] <= result["stale_input_periods"]
    assert result["stayed_failsafe_until_rearm"] == 20


def test_sighup_lands_the_episode_writes_the_summary_and_leaves_no_process(built, tmp_path):
    """A closed terminal (SIGHUP to the launcher's process group) mid-episode: the episode is aborted and landed
    (not killed), the session folder with its summary is written, and no process of the session is left."""
    import re
    import signal
    import time

    def fly(attempt: int) -> dict:
        out = tmp_path / f"hup-{attempt + 1}"
        launcher = subprocess.Popen([sys.executable, "-m", "netcatch.cli", "gs", "run", "--episodes", "3",
                                     "--no-render", "--progress-s", "1", "--out", str(out)], cwd=REPO,
                                    stdout=subprocess.PIPE,
                                    stderr=subprocess.STDOUT, text=True, start_new_session=True)
        assert launcher.stdout is not None
        running = False
        for line in launcher.stdout:  # an episode is running (a progress line each second)
            if re.search(r"episode [12]/3 \((?!0\.0 s)", line):
                running = True
                break
        assert running, "the session ended before its progress line showed a running episode"
        os.killpg(launcher.pid, signal.SIGHUP)
        rest = launcher.stdout.read()
        code = launcher.wait(timeout=120)
        time.sleep(0.5)
        survivors = [pid for pid in os.listdir("/proc") if pid.isdigit() and str(tmp_path) in
                     Path(f"/proc/{pid}/cmdline").read_bytes().decode(errors="replace")]
        s = json.loads((out / "summary.json").read_text())
        return {**s, "test": {"code": code, "survivors": survivors, "rest": rest[-2000:]}}

    def check(s: dict) -> None:
        assert s["test"]["survivors"] == [], s["test"]
        assert s["test"]["code"] != 0, s["test"]
        assert "kill" not in kinds(s) and "stop" in kinds(s)
        order = kinds(s)
        assert "arm" not in order[order.index("stop"):]  # no episode started after the stop
        # Mid-flight (the usual case) the episode is aborted and landed; a catch in the same instant ends it first.
        if s["episodes"][-1]["outcome"] == "aborted":
            row = next(r for r in s["landings"] if r["episode"] == s["episodes"][-1]["episode"])
            assert row["ok"], row

    realtime.judge_flights(fly, check, "SIGHUP session")


# A stall of one CPU that the chain cannot leave (as when a hypervisor holds a virtual CPU): the ground station's
# link to the flight computer (fc_link, which sends it the states) is pinned to CPU 0 and a busy loop at the top
# SCHED_FIFO priority holds that CPU for 40 ms every 0.3 s, while the firmware, pinned to CPU 1, goes on stepping.
# The other processes run on either CPU, as in any session: all of them on CPU 0 needed most of it, and on a
# slower machine they starved one another into failsafes with no stall at all.
STALL_CPU0_PY = textwrap.dedent("""
    import os, sys, time
    os.sched_setaffinity(0, {0})
    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(os.sched_get_priority_max(os.SCHED_FIFO)))
    end = time.monotonic() + float(sys.argv[1])
    while time.monotonic() < end:
        time.sleep(0.3)
        t0 = time.monotonic()
        while time.monotonic() - t0 < 0.04:
            pass
""")


def stall_timeline(log_path: Path) -> str:
    """The supervisor's events and nc_stallmon's stalls in time order (s from the first event), for a failure."""
    from netcatch.groundstation import analyse

    log, _, _ = analyse.read_log(log_path)
    rows = [(m.utime, f"ep {m.episode} {m.kind} {m.detail[:60]}") for _, m in log.get("NC_SUPERVISOR_EVENT", [])]
    rows += [(m.utime, f"stall source {m.source} cpu {m.cpu} lost {m.lost_us / 1e3:.1f} ms")
             for _, m in log.get("NC_HOST_STALL", [])]
    t0 = min((u for u, _ in rows), default=0)
    return "\n".join(f"{(u - t0) * 1e-6:8.3f} {text}" for u, text in sorted(rows))


@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="needs two CPUs")
def test_the_machines_stalls_are_named_as_the_cause_of_the_aborts_they_cause(built, tmp_path):
    """The chain starved of its CPU for 40 ms at a time: the link's states stop, the firmware fails safe and
    the episode is aborted, as it must be; nc_stallmon saw the stalls, and the summary names the machine as the
    cause of every such abort (machine_stall_ms), so that a lab (and these tests) can tell them from defects."""
    import re

    out = tmp_path / "stalled"
    launcher = subprocess.Popen([sys.executable, "-m", "netcatch.cli", "gs", "run",
                                 "--episodes", "3", "--no-render", "--progress-s", "1", "--out", str(out)],
                                cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    assert launcher.stdout is not None
    stall = None
    lines = []
    for line in launcher.stdout:
        lines.append(line)
        started = re.match(r"gs: started (firmware|fc_link) \(pid (\d+)\)", line)
        if started:  # the link on the CPU that stalls, the flight computer on the other (each with its threads)
            cpu = "1" if started.group(1) == "firmware" else "0"
            subprocess.run(["taskset", "-a", "-p", "-c", cpu, started.group(2)], check=True, capture_output=True)
        if stall is None and re.search(r"episode [12]/3 \((?!0\.0 s)", line):  # one is flying
            stall = subprocess.Popen([sys.executable, "-c", STALL_CPU0_PY, "40"])
    assert launcher.wait(timeout=60) in (0, 1), "".join(lines[-40:])
    if stall is not None:
        stall.kill()
        stall.wait()
    s = json.loads((out / "summary.json").read_text())
    print(s["episodes"], s["host_stalls"])
    assert stall is not None, "".join(lines[-40:])
    # (an episode after the stalls began may never arm: the firmware takes no arm on stale input)
    aborted = [e for e in s["episodes"] if e.get("outcome") == "aborted"]
    assert aborted, s["episodes"]  # the mechanism is real: a starved chain fails safe
    # every abort put down to a stall of CPU 0 (nc_stallmon, at the same priority as the staller, may see only the
    # part of a 40 ms stall after its own wake-up was due), and the injected stalls seen whole before some
    blame_ms = s["host_stalls"]["blame_ms"]
    assert all("machine_stall_ms" in e and e["machine_stall_ms"] >= blame_ms and e["machine_stall_cpu"] == 0
               for e in aborted), (aborted, stall_timeline(out / "session.lcmlog"))
    assert max(e["machine_stall_ms"] for e in aborted) >= 35.0, aborted
    assert s["host_stalls"]["at_least_blame"] >= 5 and s["host_stalls"]["by_cpu"].get("0", 0) >= 5, s["host_stalls"]
    assert all(r["ok"] for r in s["landings"]), s["landings"]
