"""Judging real-time behaviour on a machine that may not keep time.

The session's processes share two virtual CPUs with everything else the host runs; when the hypervisor holds one
of them for tens of milliseconds, the link's states stop and the firmware fails safe, as it must: on a real lab
machine that would be a real stall of the ground station. nc_stallmon, at the highest SCHED_FIFO priority (nothing
of ours runs above it), witnesses such stalls; analyse.py puts an abort down to the machine when a stall of one
control period or more came just before it (`machine_stall_ms`). A test that judges flights uses `judge_flights`:
an attempt whose check fails is flown again only when the machine stalled before an abort of that very attempt; a
failure with no such stall is a failure. Only when every attempt was disturbed so is the test skipped, saying so.
"""

from __future__ import annotations

import json
import signal
import subprocess
import typing
from pathlib import Path

import pytest

from netcatch import params as params_mod

REPO = Path(__file__).resolve().parents[1]
STALLMON = REPO / "build" / "groundstation" / "nc_stallmon"
ATTEMPTS = 3


def machine_aborts(summary: dict) -> list[dict]:
    """The aborted episodes that analyse.py put down to a stall of the ground-station machine."""
    return [e for e in summary["episodes"] if e.get("outcome") == "aborted"
            and ("machine_stall_ms" in e or "machine_steal_percent" in e)]


def judge_flights(fly: typing.Callable[[int], dict], check: typing.Callable[[dict], None], what: str,
                  attempts: int = ATTEMPTS) -> dict:
    """`fly(attempt)` runs a session and returns its summary; `check(summary)` asserts. Returns the summary that
    passed; re-flies only an attempt that failed after a machine stall had aborted one of its episodes."""
    seen = []
    for attempt in range(attempts):
        summary = fly(attempt)
        try:
            check(summary)
            return summary
        except AssertionError as exc:
            stalled = machine_aborts(summary)
            if not stalled:
                raise
            seen.append([(e["episode"], e.get("machine_stall_ms"), e.get("machine_steal_percent")) for e in stalled])
            print(f"{what}, attempt {attempt + 1}: {str(exc)[:300]}; the machine stalled (episode, ms, steal %) "
                  f"{seen[-1]} just before those aborts: flying it again")
    g = params_mod.load().groundstation
    pytest.skip(f"{what}: in each of {attempts} attempts the ground-station machine stalled for at least "
                f"{g.host_stall_blame_s * 1e3:g} ms on one CPU, or its hypervisor took at least "
                f"{100 * g.host_steal_blame_fraction:g} % of one, just before an episode aborted ((episode, ms, "
                f"steal %) per attempt: {seen}); the flight behaviour was not judged on this machine")


class StallWitness:
    """nc_stallmon for the length of a `with` block, outside any session (memq://: it publishes to nobody); its
    stalls are read from its exit line. After the block, `disturbance(at_least_ms)` says how the machine failed to
    keep time ("" when it did)."""

    def __init__(self) -> None:
        self.result: dict[str, typing.Any] | None = None
        self._proc: subprocess.Popen[str] | None = None

    def __enter__(self) -> StallWitness:
        if not STALLMON.exists():
            subprocess.run(["make", "-s", "lcm", "groundstation"], cwd=REPO, check=True, capture_output=True,
                           timeout=900)
        self._proc = subprocess.Popen([str(STALLMON), "--lcm-url", "memq://"], stdout=subprocess.PIPE,
                                      stderr=subprocess.DEVNULL, text=True)
        return self

    def __exit__(self, *exc: object) -> None:
        assert self._proc is not None
        self._proc.send_signal(signal.SIGTERM)
        out, _ = self._proc.communicate(timeout=10)
        self.result = json.loads(out.strip().splitlines()[-1])

    def steal_percent(self) -> float:
        """The largest share of one CPU that the hypervisor took during the block."""
        assert self.result is not None, "read after the with block"
        return round(max(100.0 * c["steal_us"] / max(c["wakeups"] * self.result["period_us"], 1)
                         for c in self.result["cpus"]), 1)

    def stalls_ms(self, at_least_ms: float) -> list[float]:
        assert self.result is not None, "read after the with block"
        return [lost_us * 1e-3 for _, _, source, lost_us in self.result["stalls"]
                if source == 0 and lost_us >= at_least_ms * 1e3]

    def disturbance(self, at_least_ms: float) -> str:
        """Its stalls of at least `at_least_ms` and, when the hypervisor took host_steal_blame_fraction of one CPU
        or more, that share; "" when neither."""
        stalls = [round(ms, 1) for ms in self.stalls_ms(at_least_ms)]
        steal = self.steal_percent()
        steal_blamed = steal >= 100.0 * params_mod.load().groundstation.host_steal_blame_fraction
        said = ([f"stalls of {stalls} ms"] if stalls else []) + ([f"steal {steal} %"] if steal_blamed else [])
        return ", ".join(said)
