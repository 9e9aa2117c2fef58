"""Fault injection end to end (the reliability issue): one short session per fault, run by `netcatch gs run
--inject FAULT@1.0` inside its private network namespace; the reaction and its timing are read back from the
session's log (analyse.fault_reactions) and asserted as behaviour: which state the firmware and the supervisor
reached, in how many control periods, and that nothing re-armed on its own."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from netcatch import params as params_mod

REPO = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.skipif(shutil.which("unshare") is None or os.geteuid() != 0,
                                reason="needs root and unshare for the private network namespace")


@pytest.fixture(scope="module")
def built():
    subprocess.run(["make", "-s", "lcm", "sim_c", "firmware", "groundstation"], cwd=REPO, check=True,
                   capture_output=True, timeout=1800)


def session(tmp_path: Path, fault: str, episodes: int = 1) -> dict:
    out = tmp_path / fault
    result = subprocess.run([sys.executable, "-m", "netcatch.cli", "gs", "run", "--episodes", str(episodes),
                             "--evader", "learned", "--inject", f"{fault}@1.0", "--no-render", "--out", str(out)],
                            cwd=REPO, capture_output=True, text=True, timeout=600)
    print(result.stdout[-2000:])
    assert (out / "summary.json").exists(), result.stdout[-3000:] + result.stderr[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    assert len(summary["faults"]) == 1, summary["faults"]
    print(fault, summary["faults"][0])
    return summary


def kinds(summary: dict) -> list[str]:
    return [e["kind"] for e in summary["events"]]


def test_link_loss_fails_safe_within_three_periods_and_needs_a_new_arm(built, tmp_path):
    p = params_mod.load()
    s = session(tmp_path, "link-drop", episodes=2)
    f = s["faults"][0]
    assert f["failsafe_after_periods"] <= p.firmware.stale_input_periods
    assert f["alarm_ms"] is not None  # the ground side raised the alarm
    assert f["active_again_only_after_arm"] is True
    first, second = s["episodes"]
    assert first["outcome"] == "aborted" and "failsafe" in first["detail"]
    assert second["outcome"] != "aborted"  # the explicit re-arm of the next episode flew again
    order = kinds(s)
    assert order.index("alarm") < order.index("land") < order.index("landed")


def test_mocap_dropout_coasts_then_invalid_then_hold_and_land(built, tmp_path):
    p = params_mod.load()
    s = session(tmp_path, "mocap-dropout")
    f = s["faults"][0]
    assert f["coasted_estimates"] >= 1  # the estimator coasted before giving up
    # declared invalid (and the supervisor's watchdog fired) before the 200 ms outage ended
    assert f["estimate_invalid_ms"] is not None and f["estimate_invalid_ms"] < 200.0
    assert f["watchdog_ms"] is not None and f["watchdog_ms"] < 200.0
    assert f["land_ms"] >= p.groundstation.hold_s * 1000.0 - 50.0  # held first, then landed
    assert s["episodes"][0]["outcome"] == "aborted" and "mocap" in s["episodes"][0]["detail"]
    assert "landed" in kinds(s)


def test_evader_killed_mid_episode_ends_it_safely(built, tmp_path):
    s = session(tmp_path, "kill-evader")
    f = s["faults"][0]
    assert f["watchdog_ms"] is not None and f["aborted_ms"] is not None
    assert "lost evader" in s["episodes"][0]["detail"]
    assert "landed" in kinds(s) and "session_done" in kinds(s)
    exits = {name: pr["exit_code"] for name, pr in s["processes"]["processes"].items()}
    assert exits.pop("evader") == -9 and set(exits.values()) == {0}


def test_kill_switch_cuts_the_motors_and_stays_killed(built, tmp_path):
    s = session(tmp_path, "kill-switch")
    f = s["faults"][0]
    # the next command after the request (one more may already be in flight when the switch is hit)
    assert f["periods_to_motors_off"] is not None and f["periods_to_motors_off"] <= 2
    assert f["armed_again"] is False
    assert kinds(s)[-1] == "session_done" and "kill" in kinds(s)


def test_repeated_link_losses_all_fail_safe_and_wait_for_a_rearm(built):
    """The short form of `make stress` (1,000 injections): 20 link losses of 100 ms against the firmware process."""
    from netcatch.groundstation import stress_link

    result = stress_link.run(20, "float", 0.1)
    print("link-loss stress:", result)
    assert result["violation_count"] == 0, result["violations"]
    assert result["failsafe_periods_max"] <= result["stale_input_periods"]
    assert result["stayed_failsafe_until_rearm"] == 20
