"""The mocap process, replay source: the NC_MOCAP frames of an LCM log republished at their recorded pace.

Each frame goes out when its log event's time comes round again (the log's receive timestamps, shifted to start
now), re-stamped by the same shift: utime (capture time) and the event keep their recorded spacing, so the frames'
latency_s, frame numbers and bodies are as recorded; seq is this publisher's own. --loop starts over one median
frame period after the last frame (frame numbers repeat as recorded). Malformed events are counted and skipped;
a truncated log is replayed up to the damage. SIGUSR2 / --dropout-at inject an outage like the other sources'.
"""

from __future__ import annotations

import argparse
import itertools
import signal
import statistics
import time
import typing

import lcm

from netcatch.groundstation import natnet, process


def read_frames(path: str, channel: str, nclcm: typing.Any) -> tuple[list[tuple[int, typing.Any]], int, str]:
    """[(event utime, decoded frame)] of `channel` in log order, the malformed count, and how reading ended."""
    try:
        log = lcm.EventLog(path, "r")
    except OSError as exc:
        raise ValueError(f"cannot open the log {path}: {exc}") from None
    frames: list[tuple[int, typing.Any]] = []
    malformed, ending = 0, "end of log"
    while True:
        try:
            event = log.read_next_event()
        except (OSError, ValueError) as exc:  # a truncated or damaged log: keep what came before
            ending = f"stopped at damage: {exc}"
            break
        if event is None:
            break
        if event.channel != channel:
            continue
        try:
            frames.append((event.timestamp, nclcm.mocap_frame_t.decode(event.data)))
        except Exception:  # the generated decoder raises ValueError / struct.error / others on bad data
            malformed += 1
    log.close()
    return frames, malformed, ending


class MocapReplay(process.Process):
    name = "mocap"

    def __init__(self, args: argparse.Namespace) -> None:
        super().__init__(args.lcm_url)
        self.frames, self.log_malformed, self.log_ending = read_frames(args.log, args.channel, self.nclcm)
        if not self.frames:
            raise ValueError(f"no {args.channel} frames in {args.log} ({self.log_ending})")
        if args.dropout_s < 0:
            raise ValueError("--dropout-s must not be negative")
        times = [t for t, _ in self.frames]
        gaps = [b - a for a, b in itertools.pairwise(times) if b > a]
        self.span_us = times[-1] - times[0] + (round(statistics.median(gaps)) if gaps else 5000)
        self.loop = args.loop
        self.outage = natnet.Outage(args.dropout_at, args.dropout_s)
        signal.signal(signal.SIGUSR2, lambda *_: self.outage.start())
        self.index = self.loops = self.published = 0
        self.start_delay_us = round(args.start_delay_s * 1e6)
        self.shift_us: int | None = None  # log time -> now, fixed when the loop first asks (not during start-up)
        self.detail = f"replaying {len(self.frames)} frames of {args.log}"

    def due_utime(self) -> int | None:
        if self.index >= len(self.frames):
            return None
        if self.shift_us is None:
            self.shift_us = process.utime_now() + self.start_delay_us - self.frames[0][0]
        return self.frames[self.index][0] + self.shift_us

    def wake_at(self) -> float | None:
        due = self.due_utime()
        return None if due is None else time.monotonic() + (due - process.utime_now()) * 1e-6

    def poll(self, now_s: float) -> None:
        now = process.utime_now()
        while (due := self.due_utime()) is not None and due <= now:
            recorded = self.frames[self.index][1]
            utime = recorded.utime + due - self.frames[self.index][0]
            self.index += 1
            if self.index == len(self.frames) and self.loop:
                self.index, self.loops = 0, self.loops + 1
                self.shift_us = typing.cast(int, self.shift_us) + self.span_us
            if self.outage.drops():
                continue
            msg = self.message("NC_MOCAP")
            msg.utime = utime
            msg.frame_number, msg.latency_s, msg.num_bodies = recorded.frame_number, recorded.latency_s, \
                recorded.num_bodies
            msg.body_id, msg.position_m = recorded.body_id, recorded.position_m
            msg.quaternion_wxyz, msg.tracking_valid = recorded.quaternion_wxyz, recorded.tracking_valid
            self.publish("NC_MOCAP", msg)
            self.published += 1
        done = "" if self.loop or self.index < len(self.frames) else ", finished"
        self.detail = (f"{self.published} of {len(self.frames)} frames" + (f", loop {self.loops}" if self.loop else "")
                       + (f", {self.outage.frames} in outages" if self.outage.frames else "") + done)

    def stats(self) -> dict[str, typing.Any]:
        return {"frames_in_log": len(self.frames), "frames_published": self.published, "loops": self.loops,
                "log_malformed": self.log_malformed, "log_ending": self.log_ending,
                "frames_in_outages": self.outage.frames}


def main(argv: list[str] | None = None) -> int:
    parser = process.base_parser(__doc__.splitlines()[0])
    parser.add_argument("log", help="an LCM log (lcm-logger's, e.g. a session's session.lcmlog)")
    parser.add_argument("--channel", default="NC_MOCAP", help="the channel to replay (default: %(default)s)")
    parser.add_argument("--loop", action="store_true", help="start over after the last frame")
    parser.add_argument("--start-delay-s", type=float, default=0.0, help="wait before the first frame")
    parser.add_argument("--dropout-at", type=float, default=None, metavar="S",
                        help="inject one outage S seconds after start")
    parser.add_argument("--dropout-s", type=float, default=0.2, metavar="D", help="its length (default 0.2 s)")
    return process.main_of(MocapReplay, parser, argv)


if __name__ == "__main__":
    raise SystemExit(main())
