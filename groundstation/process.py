"""What every ground-station process shares: one LCM handle, decoding with malformed messages counted and
dropped (messages.Receiver), a fixed-rate tick on an absolute schedule, the 10 Hz heartbeat, and a clean exit
on SIGTERM/SIGINT that prints the process's counters as one JSON line.

A process subclasses `Process`, subscribes channels with `on(channel, handler)` and sets `tick_hz` / `tick()`;
`run()` then serves LCM and the tick from one thread with select() on the LCM file descriptor, so handlers and
ticks never race.
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import select
import signal
import sys
import time
import typing

import lcm

from netcatch.groundstation import messages

HEALTH_OK, HEALTH_DEGRADED, HEALTH_FAILED = 0, 1, 2
HEARTBEAT_HZ = 10.0


def utime_now() -> int:
    """Microseconds of CLOCK_REALTIME: the one clock every process of a session stamps with."""
    return time.time_ns() // 1000


WORLD_PRIORITY_STEP = 10  # the simulated world's processes run this far above the ground station's


def realtime_priority(world: bool = False) -> int:
    """The SCHED_FIFO priority the launcher set for the session (NETCATCH_RT_PRIORITY; 0: none), raised by
    WORLD_PRIORITY_STEP for the simulated world: the airframe and its board run as the physical ones do, whatever the
    ground station's load (a late ground station is a lab's fault too; a late world is no lab's)."""
    priority = int(os.environ.get("NETCATCH_RT_PRIORITY", "0") or 0)
    return priority + WORLD_PRIORITY_STEP if priority > 0 and world else priority


class Process:
    name = "process"
    tick_hz = 0.0  # 0: no tick
    world = False  # part of the simulated world (the airframe through Betaflight): real-time priority above the
    # ground station's

    def __init__(self, lcm_url: str) -> None:
        self.nclcm = messages.types()
        self.lc = lcm.LCM(lcm_url)
        self.receiver = messages.Receiver()
        self.handler_errors = 0
        self.health = HEALTH_OK
        self.detail = "starting"
        self._seq: dict[str, int] = {}
        self._stop = False
        self.started_utime = utime_now()
        self._delayed: collections.deque[tuple[int, typing.Any]] = collections.deque()
        self.tick_due_s = 0.0  # the monotonic time the running tick was scheduled for (it may run late)

    # ---- messages ----
    def on(self, channel: str, handler: typing.Callable[[typing.Any], None]) -> None:
        def callback(ch: str, data: bytes) -> None:
            msg = self.receiver.decode(ch, data)
            if msg is None:
                return
            try:
                handler(msg)
            except (ValueError, TypeError, ArithmeticError, IndexError) as exc:
                # A message that decodes but holds values a handler cannot use (wrong sizes, NaN where a
                # number is needed) is counted and dropped like a malformed one.
                self.handler_errors += 1
                self.detail = f"dropped a {ch} message: {exc}"

        self.lc.subscribe(channel, callback)

    def message(self, channel: str, stream: str = "") -> typing.Any:
        """A fresh message of the channel's type with utime stamped and seq assigned (one counter per channel and
        stream: fc_link's own heartbeats and the firmware's it relays are two streams)."""
        msg = messages.message_type(channel)()
        msg.utime = utime_now()
        key = f"{channel}/{stream}"
        msg.seq = self._seq.get(key, 0)
        self._seq[key] = msg.seq + 1
        return msg

    def publish(self, channel: str, msg: typing.Any) -> None:
        self.lc.publish(channel, msg.encode())

    @property
    def messages_dropped(self) -> int:
        return sum(s.malformed for s in self.receiver.stats.values()) + self.handler_errors

    # ---- hooks ----
    def tick(self, now_s: float) -> None:
        """Called at tick_hz on an absolute schedule (monotonic seconds)."""

    def poll(self, now_s: float) -> None:
        """Called after every wake-up (message or tick); for processes with other inputs."""

    def stats(self) -> dict[str, typing.Any]:
        return {}

    def send_later(self, due_utime: int, item: typing.Any) -> None:
        """Queue an output until due_utime (a modelled latency); in due order, `due()` hands it back."""
        self._delayed.append((due_utime, item))

    def due(self) -> typing.Iterator[typing.Any]:
        """The queued outputs whose time has come, oldest first."""
        now = utime_now()
        while self._delayed and self._delayed[0][0] <= now:
            yield self._delayed.popleft()[1]

    def wake_at(self) -> float | None:
        """A monotonic time at which to wake besides the tick: the next queued output's, or None."""
        if not self._delayed:
            return None
        return time.monotonic() + (self._delayed[0][0] - utime_now()) * 1e-6

    def fileno_extra(self) -> list[int]:
        """Further file descriptors to wake on (e.g. a socket)."""
        return []

    def stop(self) -> None:
        self._stop = True

    # ---- loop ----
    def heartbeat(self) -> None:
        hb = self.message("NC_HEARTBEAT")
        hb.process, hb.pid, hb.health, hb.detail = self.name, os.getpid(), self.health, self.detail
        hb.messages_dropped = self.messages_dropped
        self.publish("NC_HEARTBEAT", hb)

    def run(self) -> int:
        priority = realtime_priority(self.world)
        if priority > 0:  # set by the launcher when permitted: SCHED_FIFO from here on, after the imports,
            try:  # for every thread already running (e.g. fc_link's CAN receiver); later ones inherit it
                for tid in os.listdir("/proc/self/task"):
                    os.sched_setscheduler(int(tid), os.SCHED_FIFO, os.sched_param(priority))
            except (PermissionError, OSError):
                self.detail = "no real-time priority"
        signal.signal(signal.SIGTERM, lambda *_: self.stop())
        signal.signal(signal.SIGINT, lambda *_: self.stop())
        fd = self.lc.fileno()
        period = 1.0 / self.tick_hz if self.tick_hz > 0 else None
        now = time.monotonic()
        next_tick = now + (period or 0.0)
        next_heartbeat = now
        while not self._stop:
            now = time.monotonic()
            deadline = min(next_heartbeat, next_tick) if period else next_heartbeat
            extra = self.wake_at()
            if extra is not None:
                deadline = min(deadline, extra)
            try:
                ready, _, _ = select.select([fd, *self.fileno_extra()], [], [], max(0.0, deadline - now))
            except InterruptedError:
                continue
            if fd in ready:
                self.lc.handle_timeout(0)
            now = time.monotonic()
            if period and now >= next_tick:
                self.tick_due_s = next_tick
                self.tick(now)
                next_tick += period
                if now - next_tick > 10 * period:  # fell far behind (suspended): restart the schedule
                    next_tick = now + period
            if now >= next_heartbeat:
                self.heartbeat()
                next_heartbeat += 1.0 / HEARTBEAT_HZ
                if now > next_heartbeat:
                    next_heartbeat = now + 1.0 / HEARTBEAT_HZ
            self.poll(now)
        summary = {"process": self.name, "messages_dropped": self.messages_dropped,
                   "channels": {ch: vars(st) for ch, st in self.receiver.stats.items()}, **self.stats()}
        print(json.dumps(summary), flush=True)
        return 0


def base_parser(description: str) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("--lcm-url", default=messages.SESSION_URL, help="LCM URL (default: %(default)s)")
    parser.add_argument("--params", default=None, help="parameter file (default: the repository's params.toml)")
    return parser


def main_of(make: typing.Callable[[argparse.Namespace], Process], parser: argparse.ArgumentParser,
            argv: list[str] | None = None) -> int:
    """Parse, build the process (a ValueError there is a configuration error: exit 2 naming it), run."""
    args = parser.parse_args(argv)
    try:
        proc = make(args)
    except ValueError as exc:
        print(f"{parser.prog}: {exc}", file=sys.stderr)
        return 2
    return proc.run()
