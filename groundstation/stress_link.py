"""`make stress` (`python -m netcatch.groundstation.stress_link`): repeated CAN link losses against the firmware
process (build/firmware/<variant>/host/nc_fc_link), driven through python-can exactly as fc_link drives it.

One injection: arm, stream states at 100 Hz, then send nothing for --drop-s (100 ms) while reading the
firmware's status; record how many of its own control periods (from the one that flew on the last state, by its
step count) and how many milliseconds after the last state it reported FAILSAFE_LAND; resume the states and check
it stays in failsafe (no re-arm without a request) and that no command was ever non-finite or had motors enabled
outside ACTIVE; then re-arm explicitly for the next one. Prints the distribution and writes it as JSON (--json).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import socket
import subprocess
import sys
import time
import typing
from pathlib import Path

import can
import numpy as np

from netcatch import layout
from netcatch import params as params_mod
from netcatch.groundstation import fc_link
from netcatch.groundstation import supervisor_states as ss
from netcatch.groundstation.can import frames
from netcatch.groundstation.session_launch import realtime_prefix
from netcatch.layout import write_atomic


class Link:
    """The ground side of the link with its counters (what fc_link does, without LCM)."""

    def __init__(self, port: int) -> None:
        self.bus = fc_link.open_bus("serial", f"socket://127.0.0.1:{port}", 10.0)
        self.db = frames.database()
        self.ids = {m.name: m.frame_id for m in self.db.messages}
        self.counters: dict[str, int] = {}
        self.stats = frames.LinkStats()
        self.violations: list[str] = []
        self.command: dict | None = None  # a command frame waiting for its status frame
        self.token = 0  # the latest FC_STATUS ARM_TOKEN: what an arm request must echo

    def send(self, name: str, values: dict[str, float]) -> None:
        counter = self.counters.get(name, 0)
        self.counters[name] = counter + 1
        self.bus.send(can.Message(arbitration_id=self.ids[name], data=frames.encode(self.db, name, values, counter),
                                  is_extended_id=False))

    def request(self, request: int) -> None:
        self.send("GS_CONTROL", {"REQUEST": request, "ARM_TOKEN": self.token, "SESSION_STATE": ss.RUNNING,
                                 "EPISODE": 0, "HEARTBEAT": self.counters.get("GS_CONTROL", 0) % 256})

    def state(self, estimate: typing.Any, evader: typing.Any) -> None:
        for name, values in fc_link.state_frames(estimate, evader):
            self.send(name, values)

    def replies(self, timeout_s: float) -> list[tuple[float, dict, dict]]:
        """(arrival monotonic s, command, status) pairs read for up to timeout_s."""
        out = []
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            frame = self.bus.recv(timeout=max(0.0, end - time.monotonic()))
            if frame is None:
                break
            values = frames.decode(self.db, frame.arbitration_id, bytes(frame.data), self.stats)
            if values is None:
                continue
            if frame.arbitration_id == self.ids["FC_COMMAND"]:
                self.command = values
            elif self.command is not None:
                self.token = int(values["ARM_TOKEN"])
                out.append((time.monotonic(), self.command, values))
                self.check(self.command, values)
                self.command = None
        return out

    def check(self, command: dict, status: dict) -> None:
        if not all(math.isfinite(command[k]) for k in ("THRUST", "WX", "WY", "WZ")):
            self.violations.append(f"non-finite command {command}")
        if command["MOTORS_ENABLED"] and int(status["MODE"]) not in (ss.FC_ACTIVE, ss.FC_FAILSAFE_LAND):
            self.violations.append(f"motors enabled in mode {int(status['MODE'])}")


class _State:
    def __init__(self, position: list[float], velocity: list[float], quaternion: list[float] | None = None) -> None:
        self.position_m, self.velocity_m_s = position, velocity
        self.quaternion_wxyz = quaternion or [1.0, 0.0, 0.0, 0.0]


def stream(link: Link, seconds: float, period_s: float, rng: np.random.Generator) -> list[tuple[float, dict, dict]]:
    """States at the control rate for `seconds`; the firmware's replies."""
    got = []
    next_t = time.monotonic()
    end = next_t + seconds
    while time.monotonic() < end:
        own = _State([*rng.uniform(-1, 1, 2), 2.0], list(rng.normal(0, 0.5, 3)))
        link.state(own, _State([1.0, 1.0, 2.0], [0.0, 0.0, 0.0]))
        next_t += period_s
        got += link.replies(max(0.0, next_t - time.monotonic()))
    return got


def run(count: int, variant: str, drop_s: float, seed: int = 0, realtime_priority: int = 0) -> dict[str, typing.Any]:
    p = params_mod.load()
    period = p.firmware.control_period_s
    binary = layout.firmware_dir(variant, "host") / "nc_fc_link"
    if not binary.exists():
        raise FileNotFoundError(f"{binary} missing: run `make firmware`")
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    prefix = realtime_prefix(realtime_priority)
    if prefix:  # the driver too, as fc_link runs in a session
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(realtime_priority))
    fw = subprocess.Popen([*prefix, str(binary), "--port", str(port)], stdout=subprocess.DEVNULL,
                          stderr=subprocess.DEVNULL)
    rng = np.random.default_rng(seed)
    periods, latencies_ms, stayed_failsafe, rearmed = [], [], 0, 0
    try:
        link = Link(port)
        stream(link, 0.05, period, rng)  # the runtime arms only on a fresh, valid state
        link.request(ss.REQUEST_ARM)
        for i in range(count):
            got = stream(link, 0.12, period, rng)
            if not got or int(got[-1][2]["MODE"]) != ss.FC_ACTIVE:
                link.request(ss.REQUEST_ARM)
                got = stream(link, 0.05, period, rng)
                if not got or int(got[-1][2]["MODE"]) != ss.FC_ACTIVE:
                    raise RuntimeError(f"injection {i}: the firmware did not arm (status {got[-1:]})")
            last_state_s = time.monotonic()
            # The link is down: nothing sent for drop_s, or longer if the firmware (descheduled on a loaded
            # machine) has not reported yet: its reaction is counted in its own control periods.
            silent = link.replies(drop_s)
            while not any(int(st["MODE"]) == ss.FC_FAILSAFE_LAND for _, _, st in silent):
                more = link.replies(0.05)
                if not more and time.monotonic() - last_state_s > 2.0:
                    raise RuntimeError(f"injection {i}: no failsafe report within 2 s: {silent}")
                silent += more
            failsafe = next(k for k, (_, _, st) in enumerate(silent) if int(st["MODE"]) == ss.FC_FAILSAFE_LAND)
            # The firmware's control periods from the one that flew on the last state (its INPUT_COUNTER) up to and
            # including the first failsafe report, by its own step count (HEARTBEAT): the runtime's
            # periods_since_input, which a reply arriving late on a loaded machine does not change.
            last_counter = (link.counters["GS_OWN_POSITION"] - 1) % 128
            replies = got + silent[:failsafe + 1]
            took = next((k for k, (_, _, st) in enumerate(replies) if int(st["INPUT_COUNTER"]) == last_counter), None)
            if took is None:
                raise RuntimeError(f"injection {i}: no reply flew on the last state (counter {last_counter})")
            periods.append((int(replies[-1][2]["HEARTBEAT"]) - int(replies[took][2]["HEARTBEAT"])) % 256 + 1)
            latencies_ms.append((silent[failsafe][0] - last_state_s) * 1e3)
            after = stream(link, 0.03, period, rng)  # the link is back
            stayed_failsafe += all(int(st["MODE"]) != ss.FC_ACTIVE for _, _, st in after)
            link.request(ss.REQUEST_ARM)
            rearmed += 1
            if (i + 1) % 100 == 0:
                print(f"stress: {i + 1}/{count} injections", flush=True)
        link.bus.shutdown()
    finally:
        fw.terminate()
        fw.wait(timeout=10)
    pct = lambda a, q: float(np.percentile(a, q))  # noqa: E731
    return {"injections": count, "drop_s": drop_s, "variant": variant, "realtime": bool(prefix),
            "failsafe_periods": {str(k): int(v) for k, v in zip(*np.unique(periods, return_counts=True), strict=True)},
            "failsafe_periods_max": int(max(periods)), "stale_input_periods": p.firmware.stale_input_periods,
            "failsafe_ms": {"median": pct(latencies_ms, 50), "p99": pct(latencies_ms, 99), "max": max(latencies_ms)},
            "stayed_failsafe_until_rearm": stayed_failsafe, "explicit_rearms": rearmed,
            "violations": link.violations[:20], "violation_count": len(link.violations),
            "link_dropped": link.stats.dropped}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m netcatch.groundstation.stress_link",
                                 description=__doc__.split("\n\n")[0])
    ap.add_argument("--count", type=int, default=1000)
    ap.add_argument("--variant", default="float", choices=("float", "int8"))
    ap.add_argument("--drop-s", type=float, default=0.1)
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--realtime-priority", type=int, default=20, help="SCHED_FIFO priority when permitted (0: off)")
    args = ap.parse_args(argv)
    t0 = time.monotonic()
    try:
        result = run(args.count, args.variant, args.drop_s, realtime_priority=args.realtime_priority)
    except (RuntimeError, FileNotFoundError, ValueError) as exc:
        print(f"stress: {exc}", file=sys.stderr)
        return 1
    result["wall_s"] = round(time.monotonic() - t0, 1)
    print(json.dumps(result, indent=1))
    if args.json:
        write_atomic(args.json, json.dumps(result, indent=1))
    ok = (result["violation_count"] == 0 and result["failsafe_periods_max"] <= result["stale_input_periods"]
          and result["stayed_failsafe_until_rearm"] == args.count)
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
