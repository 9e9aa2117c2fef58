"""`netcatch gs analyse LOG`: what a session did, from its LCM log alone (plus processes/processes.json when it is
there): per-episode outcome and time to catch; latency from the mocap frame to the command applied at the
vehicle beyond the modelled mocap latency (median, p99) and its parts; the 100 Hz loop's jitter; per-channel
message counts, rates, sequence gaps and malformed messages; the processes' exit states and CPU use; the
paper's next-state RMSE of the airframe against the nominal model (interception.md section 8: with
`--randomise-airframe` the gap a real airframe would show); episode CSVs and OSMesa PNGs. Writes
summary.json and report.md (atomically) beside the log unless --out says otherwise.
"""

from __future__ import annotations

import argparse
import itertools
import json
import mmap
import re
import struct
import sys
import typing
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from netcatch import params as params_mod
from netcatch.groundstation import landing, messages
from netcatch.groundstation import render as render_mod
from netcatch.layout import write_atomic
from netcatch.sim_c import rmse

OUTCOMES = ("catch", "pursuer_crash", "evader_crash", "double_crash", "timeout", "aborted")
EXPECTED_HZ = {"NC_MOCAP": 200.0, "NC_ESTIMATE": 200.0, "NC_VEHICLE_TRUTH": 200.0, "NC_EVADER": 100.0,
               "NC_POLICY_IO": 100.0}
STATE_NAMES = ("px", "py", "pz", "vx", "vy", "vz", "qw", "qx", "qy", "qz")


EVENT_HEADER_BYTES = 28  # an LCM log event: sync word (4), event number (8), timestamp (8), channel and data lengths
LCM_SYNC = b"\xed\xa1\xda\x01"  # the sync word that starts every event (big-endian 0xEDA1DA01)
MAX_CHANNEL_BYTES = 1000  # lcm's own limit on a channel name in a log
HEADER = struct.Struct(">IqqII")


class LogError(ValueError):
    """A log that cannot be analysed; the message names the problem."""


@dataclass
class LogIntegrity:
    """What reading a log found besides whole events."""

    events: int = 0
    corrupt_stretches: list[dict[str, int]] = field(default_factory=list)  # offset, bytes, events_lost
    truncated_bytes: int = 0  # a torn last event (lcm-logger stopped mid-write, or the file cut)
    unknown_channel_events: int = 0
    malformed_messages: int = 0  # whole events whose payload did not decode (per channel in the channel table)

    @property
    def corrupt_bytes(self) -> int:
        return sum(c["bytes"] for c in self.corrupt_stretches)

    @property
    def events_lost(self) -> int:
        return sum(c["events_lost"] for c in self.corrupt_stretches)

    def as_dict(self) -> dict[str, typing.Any]:
        return {"events": self.events, "corrupt_bytes": self.corrupt_bytes, "events_lost": self.events_lost,
                "corrupt_stretches": self.corrupt_stretches, "truncated_bytes": self.truncated_bytes,
                "unknown_channel_events": self.unknown_channel_events, "malformed_messages": self.malformed_messages}

    def note(self) -> str:
        parts = []
        if self.corrupt_stretches:
            first = self.corrupt_stretches[0]["offset"]
            parts.append(f"{len(self.corrupt_stretches)} corrupt stretch(es) of the log skipped ({self.corrupt_bytes} "
                         f"bytes from byte {first}, {self.events_lost} events lost); reading resumed at the next "
                         "event's sync word and the rest was analysed")
        if self.truncated_bytes:
            parts.append(f"the log is truncated: {self.truncated_bytes} bytes after the last whole event were "
                         "ignored; the events before them were analysed")
        if self.unknown_channel_events:
            parts.append(f"{self.unknown_channel_events} events on unknown channels ignored")
        return "; ".join(parts)


def _event_at(data: typing.Any, pos: int) -> tuple[int, int, str, int, int] | None:
    """(event number, timestamp, channel, data offset, end) of a plausible event header at pos, or None."""
    if pos + EVENT_HEADER_BYTES > len(data):
        return None
    sync, number, timestamp, channel_len, data_len = HEADER.unpack_from(data, pos)
    if sync != 0xEDA1DA01 or not 0 < channel_len < MAX_CHANNEL_BYTES or data_len >= 1 << 31:
        return None
    start = pos + EVENT_HEADER_BYTES
    try:
        channel = bytes(data[start:start + channel_len]).decode("ascii")
    except UnicodeDecodeError:
        return None
    if not channel.isprintable():
        return None
    return number, timestamp, channel, start + channel_len, start + channel_len + data_len


def _next_event(data: typing.Any, start: int) -> int | None:
    """The offset of the next sync word from `start` that begins a plausible event header."""
    while (start := data.find(LCM_SYNC, start)) != -1:
        if _event_at(data, start) is not None:
            return start
        start += 1
    return None


def scan_events(data: typing.Any, integrity: LogIntegrity) -> typing.Iterator[tuple[int, str, bytes]]:
    """(timestamp, channel, payload) of every whole event in an LCM log's bytes. A stretch that is not a whole
    event (overwritten bytes, a torn write) is skipped up to the next sync word that starts an event and recorded
    in `integrity` (where, how long, and how many events it held, from the event numbers lcm-logger counts up);
    a torn last event is recorded as truncation."""
    size, pos = len(data), 0
    expected: int | None = None  # the next event number
    pending: dict[str, int] | None = None  # the stretch just skipped, until the next event says what it held
    while pos < size:
        event = _event_at(data, pos)
        if event is not None and event[4] <= size:
            end = event[4]
            # Whole: it ends at the end of the log, where the next sync word begins, or before the next plausible
            # event (then the damage starts where it ends).
            whole = end == size or data[end:end + 4] == LCM_SYNC or (size - end < 4 and
                                                                     LCM_SYNC.startswith(bytes(data[end:size])))
            if not whole:
                resume = _next_event(data, pos + 1)
                whole = resume is None or resume >= end
            if whole:
                number, timestamp, channel, start, _ = event
                if pending is not None:
                    pending["events_lost"] = max(0, number - (expected or 0))
                    pending = None
                expected = number + 1
                integrity.events += 1
                yield timestamp, channel, bytes(data[start:end])
                pos = end
                continue
        resume = _next_event(data, pos + 1)
        tail = bytes(data[pos:pos + 4])
        if resume is None and (tail == LCM_SYNC or (len(tail) < 4 and LCM_SYNC.startswith(tail))):
            integrity.truncated_bytes = size - pos  # the last event, torn
            return
        pending = {"offset": pos, "bytes": (size if resume is None else resume) - pos, "events_lost": 0}
        integrity.corrupt_stretches.append(pending)
        if resume is None:
            return
        pos = resume


def read_log_detail(path: Path) -> tuple[dict[str, list[tuple[int, typing.Any]]], messages.Receiver, LogIntegrity]:
    """Decoded messages per channel [(log utime, msg)], the receiver's counts (malformed messages per channel), and
    what reading found besides whole events (corrupt stretches skipped, a truncated end)."""
    if not path.is_file():
        raise LogError(f"{path}: no such log file")
    receiver = messages.Receiver()
    by_channel: dict[str, list[tuple[int, typing.Any]]] = {}
    integrity = LogIntegrity()
    try:
        with open(path, "rb") as fh:
            if (size := fh.seek(0, 2)) == 0:
                raise LogError(f"{path}: an empty file, not an LCM log")
            with mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ) as data:
                for timestamp, channel, payload in scan_events(data, integrity):
                    if channel not in messages.CHANNELS:
                        integrity.unknown_channel_events += channel != "LCM_SELF_TEST"  # udpm's start-up probe
                        continue
                    msg = receiver.decode(channel, payload)
                    if msg is not None:
                        by_channel.setdefault(channel, []).append((timestamp, msg))
    except OSError as exc:
        raise LogError(f"{path}: cannot read ({exc.strerror or exc})") from None
    integrity.malformed_messages = sum(st.malformed for st in receiver.stats.values())
    if integrity.events == 0:
        raise LogError(f"{path}: not an LCM log (no whole event in its {size} bytes)")
    if not by_channel:
        note = integrity.note()
        raise LogError(f"{path}: no netcatch messages in the log" + (f" ({note})" if note else ""))
    return by_channel, receiver, integrity


def read_log(path: Path) -> tuple[dict[str, list[tuple[int, typing.Any]]], messages.Receiver, str]:
    """Decoded messages per channel [(log utime, msg)], the receiver's counts, and a note when reading skipped
    anything (corrupt stretches, a truncated end, unknown channels); everything else is kept."""
    by_channel, receiver, integrity = read_log_detail(path)
    return by_channel, receiver, integrity.note()


def _spawn_fits(p: params_mod.Params, arena_name: str, pursuer: typing.Sequence[float],
                evader: typing.Sequence[float]) -> bool:
    """Whether spawns [x, y, z, yaw] lie where task.reset draws them in that arena (pursuer anywhere with the margin,
    evader in its zone), to float32 rounding."""
    a, margin, eps = p.arena(arena_name), p.task.pursuer_spawn_margin_m, 1e-4
    half, zone_half = 0.5 * a.size_xy_m - margin, 0.5 * a.evader_zone_xy_m
    zc, zh = 0.5 * a.height_m, 0.5 * a.evader_zone_height_m
    return (abs(pursuer[0]) <= half + eps and abs(pursuer[1]) <= half + eps
            and margin - eps <= pursuer[2] <= a.height_m - margin + eps
            and abs(evader[0]) <= zone_half + eps and abs(evader[1]) <= zone_half + eps
            and zc - zh - eps <= evader[2] <= zc + zh + eps)


def log_arena(log: dict[str, list[tuple[int, typing.Any]]], p: params_mod.Params) -> tuple[str | None, str]:
    """The arena a session log was flown in, and how that is known: the supervisor's session_start event where it
    names the arena, else the episodes' spawns (only one arena's spawn volumes hold them all: the evader zones of
    the two arenas do not overlap in height). (None, why) when the log does not tell."""
    events = [ev for _, ev in log.get("NC_SUPERVISOR_EVENT", [])]
    for ev in events:
        if ev.kind == "session_start":
            named = re.search(r"\barena\W{0,4}(" + "|".join(params_mod.ARENAS) + r")\b", ev.detail)
            if named:
                return named.group(1), "named by the supervisor's session_start event"
    spawns = [(list(m.pursuer_spawn), list(m.evader_spawn)) for _, m in log.get("NC_EPISODE", [])]
    if not spawns:
        for ev in events:
            if ev.kind == "reset":
                try:
                    detail = json.loads(ev.detail)
                    spawns.append((list(detail["pursuer_spawn"]), list(detail["evader_spawn"])))
                except (ValueError, KeyError, TypeError):
                    continue
    if not spawns:
        return None, "the log holds no session_start naming the arena and no episode spawns"
    fits = [name for name in params_mod.ARENAS if all(_spawn_fits(p, name, ps, es) for ps, es in spawns)]
    if len(fits) == 1:
        return fits[0], f"the spawns of its {len(spawns)} episode(s) lie in that arena's spawn volumes only"
    if not fits:
        return None, f"the spawns of its {len(spawns)} episode(s) fit neither arena's spawn volumes"
    return None, f"the spawns of its {len(spawns)} episode(s) fit both arenas"


def resolve_arena(log: dict[str, list[tuple[int, typing.Any]]], p: params_mod.Params, path: Path,
                  arena: str | None) -> tuple[str, str]:
    """The arena to analyse `log` in: the one it was flown in; `arena` (--arena) must agree with it. Returns the
    arena and a note ("" when the log showed it)."""
    flown, how = log_arena(log, p)
    if flown is not None and arena is not None and arena != flown:
        raise LogError(f"{path}: flown in the {flown} arena ({how}), not {arena}: drop --arena or pass "
                       f"--arena {flown}")
    if flown is not None:
        return flown, ""
    chosen = arena or "small"
    return chosen, f"the arena is not known from the log ({how}); taken as {chosen}" + (
        "" if arena else " (pass --arena if it was another)")


def percentiles(values: typing.Sequence[float]) -> dict[str, float] | None:
    if len(values) == 0:
        return None
    a = np.asarray(values, np.float64)
    return {"n": int(a.size), "median": float(np.median(a)), "p99": float(np.percentile(a, 99)),
            "max": float(a.max()), "mean": float(a.mean())}


def episodes_of(log: dict[str, list[tuple[int, typing.Any]]]) -> list[dict[str, typing.Any]]:
    """One record per episode from the supervisor's events: spawns, run start, outcome, time."""
    episodes: dict[int, dict[str, typing.Any]] = {}
    for _, ev in log.get("NC_SUPERVISOR_EVENT", []):
        rec = episodes.setdefault(ev.episode, {"episode": ev.episode})
        if ev.kind == "reset":
            rec["spawns"] = json.loads(ev.detail)
        elif ev.kind == "run":
            rec["run_utime"] = ev.utime
        elif ev.kind in OUTCOMES:
            rec.update(outcome=ev.kind, time_s=round(ev.value, 3), end_utime=ev.utime, detail=ev.detail)
    return [episodes[k] for k in sorted(episodes) if k >= 0]


def seq_lost(seqs: list[int]) -> int:
    """Messages missing from a publisher's sequence numbers in arrival order; a number not above the last one
    starts a new run (a restarted process counts from 0 again)."""
    lost = 0
    for a, b in itertools.pairwise(seqs):
        lost += b - a - 1 if b > a else 0
    return lost


def channel_stats(log: dict[str, list[tuple[int, typing.Any]]], receiver: messages.Receiver) -> dict[str, dict]:
    out = {}
    for channel in messages.CHANNELS:
        items = log.get(channel, [])
        st = receiver.stats.get(channel, messages.ChannelStats())
        entry: dict[str, typing.Any] = {"messages": len(items), "malformed": st.malformed}
        if len(items) > 1:
            span = (items[-1][0] - items[0][0]) * 1e-6
            entry["rate_hz"] = round((len(items) - 1) / span, 2) if span > 0 else None
        if channel == "NC_HEARTBEAT":  # several publishers: gaps per process
            per: dict[str, list[int]] = {}
            for _, m in items:
                per.setdefault(m.process, []).append(m.seq)
            entry["per_process"] = {name: {"messages": len(seqs), "lost": seq_lost(seqs),
                                           "restarts": sum(b <= a for a, b in itertools.pairwise(seqs))}
                                    for name, seqs in sorted(per.items())}
            entry["lost"] = sum(v["lost"] for v in entry["per_process"].values())
        else:
            entry["lost"], entry["out_of_order"] = st.gaps, st.out_of_order
        if channel in EXPECTED_HZ:
            entry["expected_hz"] = EXPECTED_HZ[channel]
        out[channel] = entry
    return out


def running(utime: int, episodes: list[dict[str, typing.Any]]) -> int | None:
    for rec in episodes:
        if "run_utime" in rec and rec["run_utime"] <= utime <= rec.get("end_utime", 1 << 62):
            return rec["episode"]
    return None


def latency_and_jitter(log: dict[str, list[tuple[int, typing.Any]]], episodes: list[dict[str, typing.Any]],
                       control_period_s: float) -> dict[str, typing.Any]:
    """Mocap frame -> command at the vehicle (beyond the modelled mocap latency) and the loop's period jitter,
    from the commands the vehicle received while episodes ran."""
    modelled_us = np.median([m.latency_s for _, m in log.get("NC_MOCAP", [])] or [0.0]) * 1e6
    io_by_input = {m.input_utime: m for _, m in log.get("NC_POLICY_IO", []) if m.input_utime}
    seen: set[int] = set()
    total, ground_in, link, to_vehicle, received = [], [], [], [], []
    for _, t in log.get("NC_VEHICLE_TRUTH", []):
        key = t.command_received_utime
        if not key or key in seen or not t.command_input_utime:
            continue
        seen.add(key)
        if running(key, episodes) is None:
            continue
        total.append((key - t.command_input_utime - modelled_us) * 1e-3)
        received.append(key)
        io = io_by_input.get(t.command_input_utime)
        if io is not None:
            ground_in.append((io.sent_utime - io.input_utime - modelled_us) * 1e-3)
            link.append((io.utime - io.sent_utime) * 1e-3)
            to_vehicle.append((key - io.utime) * 1e-3)
    periods = []
    for a, b in itertools.pairwise(received):
        if running(a, episodes) == running(b, episodes):
            periods.append((b - a) * 1e-3)
    period_ms = control_period_s * 1e3
    jitter = [abs(p - period_ms) for p in periods]
    return {"modelled_mocap_latency_ms": modelled_us * 1e-3,
            "mocap_to_command_ms": percentiles(total),
            "parts_ms": {"mocap_to_can_send": percentiles(ground_in), "can_round_trip_with_firmware": percentiles(link),
                         "fc_link_to_vehicle": percentiles(to_vehicle)},
            "loop_period_ms": percentiles(periods), "loop_jitter_ms": percentiles(jitter)}


def host_stalls(log: dict[str, list[tuple[int, typing.Any]]], episodes: list[dict[str, typing.Any]],
                g: params_mod.GroundstationParams) -> dict[str, typing.Any]:
    """The machine's stalls (nc_stallmon's NC_HOST_STALL), and the aborted episodes they explain. An abort is put
    down to the ground-station machine, not to the flight code, when just before it one CPU was not given to us:
    a late wake-up of at least host_stall_blame_s overlapping the host_stall_window_s before the abort (sets
    `machine_stall_ms`), or the hypervisor took at least host_steal_blame_fraction of one CPU over the
    host_steal_window_s before it (`machine_steal_percent`). Either starves some process of the chain: the link's
    states stop and the firmware fails safe, as it must. `machine_stall_cpu`: the CPU."""
    kind = messages.types().host_stall_t
    stalls = [m for _, m in log.get("NC_HOST_STALL", [])]
    late = [m for m in stalls if m.source == kind.LATE_WAKEUP]
    steal = [m for m in stalls if m.source == kind.STEAL]
    blame_us, window_us = g.host_stall_blame_s * 1e6, g.host_stall_window_s * 1e6
    steal_window_us = g.host_steal_window_s * 1e6
    span_us = max((m.over_us for m in steal), default=0)
    for rec in episodes:
        if rec.get("outcome") != "aborted":
            continue
        t = rec["end_utime"]
        # (a late wake-up proves a stall of the machine only at real-time priority: at ordinary priority the
        # session's own load delays it too)
        near = [m for m in late if m.priority > 0 and m.lost_us >= blame_us and m.utime - m.lost_us <= t
                and m.utime >= t - window_us]
        if near:
            worst = max(near, key=lambda m: m.lost_us)
            rec["machine_stall_ms"], rec["machine_stall_cpu"] = round(worst.lost_us * 1e-3, 1), worst.cpu
            continue
        taken: dict[int, float] = {}  # the spans that ended in the window (the last may reach past the abort)
        for m in steal:
            if t - steal_window_us < m.utime <= t + m.over_us:
                taken[m.cpu] = taken.get(m.cpu, 0.0) + m.lost_us
        if taken:
            cpu = max(taken, key=lambda c: taken[c])
            share = taken[cpu] / (steal_window_us + span_us)
            if share >= g.host_steal_blame_fraction:
                rec["machine_steal_percent"], rec["machine_stall_cpu"] = round(100.0 * share, 1), cpu
    by_cpu: dict[str, int] = {}
    for m in late:
        by_cpu[str(m.cpu)] = by_cpu.get(str(m.cpu), 0) + 1
    return {"stalls": len(late), "at_least_blame": sum(m.lost_us >= blame_us for m in late),
            "max_ms": round(max((m.lost_us for m in late), default=0) * 1e-3, 1), "by_cpu": by_cpu,
            "steal_reports": len(steal), "steal_ms": round(sum(m.lost_us for m in steal) * 1e-3, 1),
            "priority": stalls[0].priority if stalls else None, "report_ms": g.host_stall_report_s * 1e3,
            "blame_ms": g.host_stall_blame_s * 1e3,
            "aborts_explained": [r["episode"] for r in episodes
                                 if "machine_stall_ms" in r or "machine_steal_percent" in r]}


def trajectories(log: dict[str, list[tuple[int, typing.Any]]], episodes: list[dict[str, typing.Any]]
                 ) -> dict[int, np.ndarray]:
    """Per episode: rows [t, pursuer p v q, evader p v q] at the vehicle's 200 Hz while it flew."""
    evader = [(m.utime, m) for _, m in log.get("NC_EVADER", [])]
    ev_times = np.array([u for u, _ in evader], np.int64)
    out: dict[int, list[list[float]]] = {}
    for _, t in log.get("NC_VEHICLE_TRUTH", []):
        rec = next((r for r in episodes if r["episode"] == t.episode and "run_utime" in r), None)
        if rec is None or t.pinned or not (rec["run_utime"] <= t.utime <= rec.get("end_utime", 1 << 62) + 10_000):
            continue
        k = int(np.searchsorted(ev_times, t.utime, side="right")) - 1
        if k < 0:
            continue
        e = evader[k][1]
        out.setdefault(t.episode, []).append([(t.utime - rec["run_utime"]) * 1e-6, *t.position_m, *t.velocity_m_s,
                                              *t.quaternion_wxyz, *e.position_m, *e.velocity_m_s,
                                              *e.quaternion_wxyz])
    return {k: np.asarray(v) for k, v in out.items()}


def write_csv(path: Path, rows: np.ndarray) -> None:
    header = ["t"] + [f"{who}_{n}" for who in ("pursuer", "evader") for n in STATE_NAMES]
    lines = [",".join(header)] + [",".join(f"{x:.9g}" for x in row) for row in rows]
    write_atomic(path, "\n".join(lines) + "\n")


def state17(m: typing.Any) -> list[float]:
    """A vehicle_truth_t as the simulator's 17 values (p, v, q, w, motors)."""
    return [*m.position_m, *m.velocity_m_s, *m.quaternion_wxyz, *m.body_rate_rad_s, *m.motor_speed_rad_s]


def airframe_rmse(params: params_mod.Params, log: dict[str, list[tuple[int, typing.Any]]]) -> dict[str, typing.Any]:
    """The paper's next-state RMSE: the nominal JAX model predicts 10 ms ahead from each logged true state with the
    logged delay line of applied commands; samples where the command stayed the same for the 10 ms."""
    truths = [m for _, m in log.get("NC_VEHICLE_TRUTH", [])]
    if len(truths) < 3:
        return {"samples": 0}
    tick_s = 1.0 / params.groundstation.mocap_rate_hz
    per_tick = round(tick_s / params.sim.dt_inner_s)
    ticks_per_env = round(params.dt_env_s / tick_s)
    history_ticks = -(-params.max_command_delay_steps // per_tick)
    starts, hists, cmds, targets = [], [], [], []
    for i in range(history_ticks, len(truths) - ticks_per_env):
        window = truths[i - history_ticks:i + ticks_per_env + 1]
        if any(w.pinned or w.episode != window[0].episode for w in window):
            continue
        if window[-1].seq - window[0].seq != len(window) - 1:  # a lost message would misalign the delay line
            continue
        future = [tuple(w.applied_command) for w in truths[i + 1:i + ticks_per_env + 1]]
        if len(set(future)) != 1:
            continue
        past = np.asarray([w.applied_command for w in truths[i - history_ticks + 1:i + 1]], np.float64)
        hists.append(np.repeat(past, per_tick, axis=0)[-params.max_command_delay_steps:])
        starts.append(state17(truths[i]))
        targets.append(state17(truths[i + ticks_per_env]))
        cmds.append(future[0])
    if not starts:
        return {"samples": 0}
    result = rmse.predicted_rmse(params, np.asarray(starts), np.asarray(hists), np.asarray(cmds, np.float64),
                                 np.asarray(targets))
    return {**result, "paper": rmse.PAPER}


def fault_reactions(log: dict[str, list[tuple[int, typing.Any]]], injected: list[dict[str, typing.Any]],
                    control_period_s: float) -> list[dict[str, typing.Any]]:
    """For each injected fault, the reaction found in the log and how long it took (ms from the injection)."""
    io = [m for _, m in log.get("NC_POLICY_IO", [])]
    events = [m for _, m in log.get("NC_SUPERVISOR_EVENT", [])]
    estimates = [m for _, m in log.get("NC_ESTIMATE", [])]

    def after(items: list[typing.Any], t: int, pred: typing.Callable[[typing.Any], bool]) -> typing.Any:
        return next((m for m in items if m.utime >= t and pred(m)), None)

    def ms(m: typing.Any, t0: int) -> float | None:
        return None if m is None else round((m.utime - t0) * 1e-3, 3)

    out = []
    for inj in injected:
        t0, fault = inj["utime"], inj["fault"]
        rec: dict[str, typing.Any] = {"fault": fault, "episode": inj["episode"],
                                      "at_episode_time_s": round(inj["episode_time_s"], 3)}
        if fault == "link-drop":
            failsafe = after(io, t0, lambda m: m.mode == 2)
            last_input = next((m for m in reversed(io) if m.utime < t0 and m.input_utime), None)
            if failsafe is not None and last_input is not None:
                # firmware steps on its own timer between the last state it got and the failsafe it reported
                rec["failsafe_after_periods"] = sum(1 for m in io if last_input.utime < m.utime <= failsafe.utime)
                rec["failsafe_after_last_state_ms"] = ms(failsafe, last_input.utime)
            rec["alarm_ms"] = ms(after(events, t0, lambda m: m.kind == "alarm"), t0)
            if failsafe is not None:
                rearm = after(io, failsafe.utime, lambda m: m.mode == 1)
                rec["active_again_only_after_arm"] = rearm is None or any(
                    e.kind == "arm" and failsafe.utime < e.utime <= rearm.utime for e in events)
        elif fault == "mocap-dropout":
            first_invalid = after(estimates, t0, lambda m: not m.valid)
            coasting = [m for m in estimates if t0 <= m.utime < (first_invalid.utime if first_invalid else 1 << 62)
                        and m.last_mocap_utime < t0]
            rec["coasted_estimates"] = len(coasting)
            rec["estimate_invalid_ms"] = ms(first_invalid, t0)
            # The hold starts at the supervisor's first reaction: its stale-mocap watchdog, or the alarm when the
            # firmware failed safe first (fc_link stops sending on an estimate coasting beyond flight_coast_max_s).
            rec["abort_ms"] = ms(after(events, t0, lambda m: m.kind in ("watchdog", "alarm")), t0)
            rec["failsafe_ms"] = ms(after(io, t0, lambda m: m.mode == 2), t0)
            rec["land_ms"] = ms(after(events, t0, lambda m: m.kind == "land"), t0)
        elif fault == "kill-evader":
            rec["watchdog_ms"] = ms(after(events, t0, lambda m: m.kind == "watchdog" and "evader" in m.detail), t0)
            rec["aborted_ms"] = ms(after(events, t0, lambda m: m.kind == "aborted"), t0)
        elif fault == "kill-switch":
            off = after(io, t0, lambda m: not m.motors_enabled and m.mode == 4)
            rec["motors_off_killed_ms"] = ms(off, t0)
            rec["periods_to_motors_off"] = None if off is None else sum(1 for m in io if t0 <= m.utime <= off.utime)
            rec["armed_again"] = any(m.mode == 1 for m in io if off is not None and m.utime > off.utime)
        out.append(rec)
    return out


def betaflight_figures(log: dict[str, list[tuple[int, typing.Any]]],
                       processes: dict[str, typing.Any] | None) -> dict[str, typing.Any] | None:
    """A session flown through Betaflight (NC_RC_FRAME in the log): the radio path's frames (rate, mocap -> RC frame
    latency, channels out of range), the physics bridge's step figures and the SITL's CPU (from processes.json);
    None for a session without Betaflight."""
    frames = [m for _, m in log.get("NC_RC_FRAME", [])]
    if not frames:
        return None
    latency = [(m.utime - m.input_utime) * 1e-3 for m in frames if m.input_utime > 0]
    span_s = (frames[-1].utime - frames[0].utime) * 1e-6
    out: dict[str, typing.Any] = {
        "rc_frames": len(frames), "rc_rate_hz": round((len(frames) - 1) / span_s, 2) if span_s > 0 else None,
        "mocap_to_rc_frame_ms": percentiles(latency),
        "channels_out_of_range": sum(any(not 1000 <= c <= 2000 for c in m.channels) for m in frames),
        "armed_frames": sum(bool(m.armed) for m in frames)}
    states = (processes or {}).get("processes") or {}
    final = {name: (st or {}).get("final_stats") or {} for name, st in states.items()}
    bridge = final.get("vehicle", {}).get("betaflight_bridge")
    if bridge:
        out["bridge"] = bridge
    flights = final.get("vehicle", {}).get("betaflight_bridge_episodes")
    if flights:
        out["bridge_episodes"] = [{**f, "late_share": round(f["late_steps"] / max(1, f["steps"]), 4)}
                                  for f in flights]
    sitl = final.get("betaflight", {})
    wall = states.get("betaflight", {}).get("wall_s")
    if sitl.get("sitl_cpu_s") is not None and wall:
        out["sitl_cpu_s"], out["sitl_cpu_percent"] = sitl["sitl_cpu_s"], round(100.0 * sitl["sitl_cpu_s"] / wall, 1)
    radio = final.get("radio", {})
    for key in ("hover_channel", "identify_s", "switch_cycles", "land_frames", "refused_commands"):
        if key in radio:
            out[key] = radio[key]
    return out


def analyse_session(out: Path, params: params_mod.Params, arena: str | None, render: bool = True,
                    log_path: Path | None = None) -> dict[str, typing.Any]:
    """Analyse a session log into `out`. `arena` None: the arena the log shows; given, it must agree (LogError)."""
    log_path = log_path or out / "session.lcmlog"
    log, receiver, integrity = read_log_detail(log_path)
    arena, arena_note = resolve_arena(log, params, log_path, arena)
    note = "; ".join(n for n in (integrity.note(), arena_note) if n)
    episodes = episodes_of(log)
    processes_file = log_path.parent / "processes" / "processes.json"
    processes = json.loads(processes_file.read_text()) if processes_file.exists() else None
    summary: dict[str, typing.Any] = {"log": str(log_path), "arena": arena, "note": note,
                                      "log_integrity": integrity.as_dict()}
    finished = [e for e in episodes if "outcome" in e]
    summary["host_stalls"] = host_stalls(log, episodes, params.groundstation)
    summary["episodes"] = [{k: e[k] for k in ("episode", "outcome", "time_s", "detail", "machine_stall_ms",
                                              "machine_steal_percent", "machine_stall_cpu", "spawns") if k in e}
                           for e in episodes]
    summary["catch_rate"] = (sum(e["outcome"] == "catch" for e in finished) / len(finished)) if finished else None
    catches = [e["time_s"] for e in finished if e["outcome"] == "catch"]
    summary["time_to_catch_s"] = percentiles(catches)
    summary["timing"] = latency_and_jitter(log, episodes, params.firmware.control_period_s)
    summary["channels"] = channel_stats(log, receiver)
    summary["processes"] = processes
    summary["rmse"] = airframe_rmse(params, log)
    summary["faults"] = fault_reactions(log, (processes or {}).get("injected", []), params.firmware.control_period_s)
    summary["landings"] = landing.landings(log, (processes or {}).get("injected", []),
                                           0.5 * params.arena(arena).size_xy_m)
    summary["deaths"] = (processes or {}).get("deaths", [])
    summary["betaflight"] = betaflight_figures(log, processes)
    if summary["betaflight"] is not None:  # beside it, our model with its rate loop fitted to Betaflight's
        summary["rmse_airframe_betaflight"] = airframe_rmse(params.airframe("betaflight"), log)
        late = {f["episode"]: f for f in summary["betaflight"].get("bridge_episodes", [])}
        for e in summary["episodes"]:  # how late the bridge ran while each episode flew, beside its outcome
            if e["episode"] in late:
                e["bridge_late_share"] = late[e["episode"]]["late_share"]
                e["bridge_late_wakeups_5ms"] = late[e["episode"]]["late_wakeups_5ms"]
    events = [{"utime": ev.utime, "episode": ev.episode, "kind": ev.kind, "detail": ev.detail[:200]}
              for _, ev in log.get("NC_SUPERVISOR_EVENT", []) if ev.kind not in ("reset",)]
    summary["events"] = events
    images: list[str] = []
    for k, rows in sorted(trajectories(log, episodes).items()):
        csv = out / f"episode_{k:03d}.csv"
        write_csv(csv, rows)
        if render:
            rec = next(e for e in episodes if e["episode"] == k)
            outcome = rec.get("outcome", "none")
            title = f"episode {k}: {outcome.replace('_', ' ')} after {rec.get('time_s', '?')} s"
            paths = render_mod.render(csv, out / f"episode_{k:03d}", arena=arena, title=title, combined=True,
                                      outcome=outcome if outcome in render_mod.OUTCOMES else "none")
            images += [str(p.relative_to(out)) for p in paths]
    summary["images"] = images
    write_atomic(out / "summary.json", json.dumps(summary, indent=1, default=float))
    write_atomic(out / "report.md", report(summary))
    return summary


def _fmt(stats: dict[str, float] | None, key: str, digits: int = 3) -> str:
    return "-" if not stats else f"{stats[key]:.{digits}f}"


def report(s: dict[str, typing.Any]) -> str:
    lines = ["# netcatch ground-station session", "", f"Log: `{s['log']}`, arena {s['arena']}.", ""]
    if s["note"]:
        lines += [f"Note: {s['note']}", ""]
    rate = s["catch_rate"]
    lines += ["## Episodes", "", f"Catch rate: {'-' if rate is None else f'{100 * rate:.1f} %'} "
              f"of {sum('outcome' in e for e in s['episodes'])} finished episodes.", "",
              "| episode | outcome | time (s) | detail |", "|---:|---|---:|---|"]
    for e in s["episodes"]:
        stall = (f" (after a {e['machine_stall_ms']} ms stall of CPU {e['machine_stall_cpu']} of the ground-station "
                 f"machine)" if "machine_stall_ms" in e else
                 f" (the hypervisor took {e['machine_steal_percent']} % of CPU {e['machine_stall_cpu']} just before)"
                 if "machine_steal_percent" in e else "")
        lines.append(f"| {e['episode']} | {e.get('outcome', 'unfinished')} | {e.get('time_s', '-')} | "
                     f"{e.get('detail', '')}{stall} |")
    h = s.get("host_stalls")
    steal = (s.get("processes") or {}).get("steal_percent", "-")
    if h:
        lines += ["", f"Machine stalls (a top-priority thread woke >= {h['report_ms']:g} ms late on one CPU, "
                  f"nc_stallmon): {h['stalls']}, of which {h['at_least_blame']} >= {h['blame_ms']:g} ms; longest "
                  f"{h['max_ms']} ms. Aborts put down to them: {h['aborts_explained'] or 'none'}. CPU time taken by "
                  f"the hypervisor (steal) during the session: {steal} %."]
    t = s["timing"]
    lines += ["", "## Latency and jitter (loopback, this machine)", "",
              f"Mocap frame to command applied at the vehicle, beyond the modelled mocap latency of "
              f"{t['modelled_mocap_latency_ms']:.1f} ms:", "", "| path | n | median (ms) | p99 (ms) | max (ms) |",
              "|---|---:|---:|---:|---:|"]
    rows = [("mocap -> command at the vehicle", t["mocap_to_command_ms"])] + \
        [(k.replace("_", " "), v) for k, v in t["parts_ms"].items()] + \
        [("100 Hz loop period", t["loop_period_ms"]), ("100 Hz loop jitter, abs(period - 10 ms)", t["loop_jitter_ms"])]
    for name, st in rows:
        lines.append(f"| {name} | {st['n'] if st else 0} | {_fmt(st, 'median')} | {_fmt(st, 'p99')} | "
                     f"{_fmt(st, 'max')} |")
    bf = s.get("betaflight")
    if bf:
        b = bf.get("bridge") or {}
        lat_rc = bf["mocap_to_rc_frame_ms"]
        lines += ["", "## Betaflight (the board: its SITL, over the radio path)", "",
                  f"RC frames: {bf['rc_frames']} at {bf['rc_rate_hz']} Hz, {bf['channels_out_of_range']} with a "
                  f"channel outside 1000-2000; mocap frame -> RC frame median {_fmt(lat_rc, 'median')} ms, p99 "
                  f"{_fmt(lat_rc, 'p99')} ms. Hover throttle channel {bf.get('hover_channel', '-')} (identified in "
                  f"{bf.get('identify_s', '-')} s); ARM switch cycled {bf.get('switch_cycles', '-')} times; "
                  f"{bf.get('land_frames', 0)} frames of the flight computer's land flown by the ground station.",
                  "", f"Physics bridge: {b.get('steps', '-')} steps of 1 ms, {100 * b.get('late_share', 0):.2f} % "
                  f"late (flown on an older gyro reading), {b.get('missed_replies', '-')} of "
                  f"{b.get('exchanges', '-')} exchanges without Betaflight's reply in time, reply latency mean "
                  f"{b.get('reply_latency_mean_ms', '-')} ms, schedule restarts {b.get('resyncs', '-')}. SITL CPU "
                  f"{bf.get('sitl_cpu_percent', '-')} % of one core."]
    lines += ["", "## Channels", "", "| channel | messages | rate (Hz) | expected | lost | malformed |",
              "|---|---:|---:|---:|---:|---:|"]
    for ch, c in s["channels"].items():
        lines.append(f"| {ch} | {c['messages']} | {c.get('rate_hz', '-')} | {c.get('expected_hz', '-')} | "
                     f"{c['lost']} | {c['malformed']} |")
    if s["processes"]:
        lines += ["", "## Processes", ""]
        if s["processes"]["failure"]:
            lines += [f"Session failure: {s['processes']['failure']}", ""]
        lines += ["| process | exit | wall (s) | CPU (s) | CPU % | RSS (kB) first / last / max | RSS growth (kB/min) |",
                  "|---|---:|---:|---:|---:|---:|---:|"]
        for name, pr in s["processes"]["processes"].items():
            m = pr.get("rss_kb")
            mem = f"{m['first']} / {m['last']} / {m['max']} | {m['growth_kb_per_min']}" if m else "- | -"
            lines.append(f"| {name} | {pr['exit_code']} | {pr['wall_s']} | {pr['cpu_s']} | {pr['cpu_percent']} | "
                         f"{mem} |")
    if s.get("faults"):
        lines += ["", "## Injected faults and reactions (ms from the injection)", ""]
        for f in s["faults"]:
            lines.append(f"- {f['fault']} at {f['at_episode_time_s']} s of episode {f['episode']}: " +
                         ", ".join(f"{k} {v}" for k, v in f.items() if k not in ("fault", "episode",
                                                                                 "at_episode_time_s")))
    if s.get("deaths"):
        lines += ["", "## Processes that died", ""]
        lines += [f"- {d['name']} (exit {d['exit_code']}) in episode {d['episode']}: "
                  + ("restarted" if d["restarted"] else "not restarted: the session ended after the landing")
                  for d in s["deaths"]]
    if s.get("landings"):
        lines += ["", "## Failsafe landings (from the vehicle's true state)", "",
                  f"Goal: tilt below {landing.LEVEL_TILT_DEG:.0f} deg within {landing.LEVEL_WITHIN_S} s, touchdown at "
                  f"<= {landing.TOUCHDOWN_MAX_M_S} m/s, motors off only on the ground.", "",
                  "| episode | cause | board | height m | tilt deg | level after s | max tilt after 0.5 s | "
                  "touchdown m/s (vertical) | drift m | left the arena | motors off in air | ok |",
                  "|---|---|---|---:|---:|---:|---:|---:|---:|---|---|---|"]
        for f in s["landings"]:
            lines.append(f"| {f['episode']} | {f['fault'] or '-'} | {f['reason']} | {f['start_height_m']} | "
                         f"{f['start_tilt_deg']} | {f['level_after_s']} | {f['max_tilt_after_0_5_s_deg']} | "
                         f"{f.get('touchdown_vertical_m_s', 'none')} | {f.get('drift_m', '-')} | "
                         f"{f.get('left_arena', '-')} | {f['motors_off_in_air']} | {f['ok']} |")
    r, fitted = s["rmse"], s.get("rmse_airframe_betaflight") or {}
    if r.get("samples"):
        lines += ["", "## Next-state RMSE of the airframe against the nominal model (10 ms)", "",
                  f"{r['samples']} samples. Paper (real flights) in the last column."
                  + (" Through Betaflight also against our model with its rate loop fitted to Betaflight's "
                     "(params.toml [airframe_betaflight])." if fitted.get("samples") else ""), "",
                  "| quantity | this session | " + ("fitted rate loop | " if fitted.get("samples") else "")
                  + "paper |", "|---|---:|---:|" + ("---:|" if fitted.get("samples") else "")]
        for key, paper in r["paper"].items():
            lines.append(f"| {key} | {r[key]:.2e} | " + (f"{fitted[key]:.2e} | " if fitted.get("samples") else "")
                         + f"{paper} |")
    if s["images"]:
        combined = [img for img in s["images"] if Path(img).stem.count("_") == 1]  # episode_NNN.png
        lines += ["", "## Trajectories (perspective, top, side)", ""] + [f"![{img}]({img})" for img in combined]
    return "\n".join(lines) + "\n"


def console_summary(s: dict[str, typing.Any]) -> str:
    t = s["timing"]
    lat, jit = t["mocap_to_command_ms"], t["loop_jitter_ms"]
    outcomes = ", ".join(f"{e['episode']}: {e.get('outcome', 'unfinished')} ({e.get('time_s', '-')} s)"
                         for e in s["episodes"])
    lost = sum(c["lost"] for c in s["channels"].values())
    h = s.get("host_stalls") or {}
    steal = (s.get("processes") or {}).get("steal_percent")
    stalls = (f"\nthe machine stalled >= {h['blame_ms']:g} ms {h['at_least_blame']} times (longest {h['max_ms']} ms)"
              + (f"; aborts put down to it: episodes {h['aborts_explained']}" if h["aborts_explained"] else "")
              if h.get("at_least_blame") else "")
    bf = s.get("betaflight")
    if bf:
        b = bf.get("bridge") or {}
        lat_rc = bf["mocap_to_rc_frame_ms"]
        stalls += (f"\nBetaflight: {bf['rc_frames']} RC frames at {bf['rc_rate_hz']} Hz, mocap -> RC frame median "
                   f"{_fmt(lat_rc, 'median')} ms, p99 {_fmt(lat_rc, 'p99')} ms; "
                   f"bridge {b.get('steps', '-')} steps, {100 * b.get('late_share', 0):.2f} % late; SITL CPU "
                   f"{bf.get('sitl_cpu_percent', '-')} %")
    return (f"episodes: {outcomes}\n"
            f"mocap -> command beyond the modelled latency: median {_fmt(lat, 'median')} ms, p99 {_fmt(lat, 'p99')} ms;"
            f" loop jitter p99 {_fmt(jit, 'p99')} ms; messages lost {lost}{stalls}"
            + (f"; the hypervisor took {steal:g} % of the CPUs (steal)" if steal else ""))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="netcatch gs analyse", description=__doc__.split("\n\n")[0])
    ap.add_argument("log", type=Path, help="an LCM log of a session (session.lcmlog)")
    ap.add_argument("--out", type=Path, default=None, help="folder for summary, report, CSVs, PNGs (default: the "
                                                          "log's folder)")
    ap.add_argument("--arena", default=None, choices=params_mod.ARENAS,
                    help="the arena the log was flown in (default: the one the log shows; a mismatch is refused)")
    ap.add_argument("--params", default=None)
    ap.add_argument("--no-render", action="store_true")
    args = ap.parse_args(argv)
    out = args.out or args.log.parent
    try:
        params = params_mod.load(args.params)
        if out.exists() and not out.is_dir():
            raise LogError(f"--out {out}: is a file, not a folder")
        out.mkdir(parents=True, exist_ok=True)
        summary = analyse_session(out, params, args.arena, render=not args.no_render, log_path=args.log)
    except (LogError, params_mod.ParamsError, OSError) as exc:
        print(f"netcatch gs analyse: {exc}", file=sys.stderr)
        return 1
    print(console_summary(summary))
    if summary["note"]:
        print(f"note: {summary['note']}")
    r = summary["rmse"]
    if r.get("samples"):
        print("next-state RMSE (paper's real flights in brackets): " + ", ".join(
            f"{k} {r[k]:.2e} ({v})" for k, v in r["paper"].items()))
    fitted = summary.get("rmse_airframe_betaflight") or {}
    if fitted.get("samples"):
        print("  with the rate loop fitted to Betaflight's: " + ", ".join(
            f"{k} {fitted[k]:.2e}" for k in r["paper"]))
    print(f"wrote {out / 'summary.json'} and {out / 'report.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
