"""The fc_link process: the ground side of the flight-computer link. From every other state estimate (100 Hz of
the 200 Hz mocap) and the latest evader state it builds the DBC's five state frames, plus GS_CONTROL (10 Hz and
whenever the supervisor makes a new request), sends them through python-can, and turns the firmware's
FC_COMMAND + FC_STATUS replies into NC_POLICY_IO for the vehicle. It relays the firmware's status as the
"firmware" heartbeat, 10 Hz on an absolute schedule. Bad frames (checksum, id, length, a duplicate or stale
counter: frames.decode) are counted (frames.LinkStats) and dropped. Every GS_CONTROL echoes the ARM_TOKEN of the
latest FC_STATUS: the firmware acts on an ARM or DISARM only with its current token (a request sent before any
status, or racing a token change, is refused and counted there; the supervisor retries arms), so a recorded or
repeated request cannot act again (groundstation/README.md, "The CAN link's threat model").

Transport (groundstation.md section 3): python-can `serial` framing over TCP to the firmware process or QEMU's
UART (`--can-interface serial --can-channel socket://127.0.0.1:PORT`, the default), or any python-can
interface, e.g. `socketcan` on a lab adapter (`--can-interface socketcan --can-channel can0`).

While the supervisor holds (hold, killed) no state frames go out, so the firmware's own stale-input failsafe
takes over (it lands, then motors off); nor on an estimate that has coasted longer than
groundstation.flight_coast_max_s (mocap lost: the policy does not fly blind), nor while the evader's state is
older than EVADER_STALE_S (a dead or hung evader process: the firmware fails safe within its stale-input periods
instead of flying on a frozen opponent). In LAND they go out again, so that the firmware, still in its failsafe,
sees the vehicle down and stops the motors on the ground rather than on its timer. GS_CONTROL keeps its 10 Hz,
with the kill request in every frame once killed (a kill lost on the bus, or taken by the firmware as the first
frame of a resynchronisation, is sent again). SIGUSR2 injects a link loss: nothing sent for --link-drop-s.
"""

from __future__ import annotations

import argparse
import math
import signal
import socket
import threading
import time
import typing

import can
import numpy as np

from netcatch import params as params_mod
from netcatch.groundstation import process
from netcatch.groundstation import supervisor_states as ss
from netcatch.groundstation.can import frames

CONTROL_PERIOD_S = 0.1  # GS_CONTROL at 10 Hz besides every new request (the DBC's comment)
HOLDING = (ss.HOLD, ss.KILLED)
EVADER_STALE_S = 0.1  # an opponent state older than this (10 of its 100 Hz periods) is no state to fly on


def state_frames(estimate: typing.Any, evader: typing.Any) -> list[tuple[str, dict[str, float]]]:
    """The five state frames' signal values (quaternion sent with w >= 0, as the DBC says)."""
    q = np.asarray(estimate.quaternion_wxyz, np.float64)
    q = -q if q[0] < 0 else q
    p, v = estimate.position_m, estimate.velocity_m_s
    op, ov = evader.position_m, evader.velocity_m_s
    clip = lambda x, lim: float(min(max(x, -lim), lim))  # noqa: E731 - the signals' physical range
    return [("GS_OWN_POSITION", {"PX": clip(p[0], 32.767), "PY": clip(p[1], 32.767), "PZ": clip(p[2], 32.767)}),
            ("GS_OWN_VELOCITY", {"VX": clip(v[0], 32.767), "VY": clip(v[1], 32.767), "VZ": clip(v[2], 32.767)}),
            ("GS_OWN_ATTITUDE", {"QX": clip(q[1], 1.0), "QY": clip(q[2], 1.0), "QZ": clip(q[3], 1.0)}),
            ("GS_OPPONENT_POSITION", {"PX": clip(op[0], 32.767), "PY": clip(op[1], 32.767),
                                      "PZ": clip(op[2], 32.767)}),
            ("GS_OPPONENT_VELOCITY", {"VX": clip(ov[0], 32.767), "VY": clip(ov[1], 32.767),
                                      "VZ": clip(ov[2], 32.767)})]


def decoded_state(db: typing.Any, payloads: list[tuple[int, bytes]]) -> list[float]:
    """The 16 state values exactly as the firmware decodes them from the frames, bit for bit: each signal
    (float)(raw * scale) as firmware/core/nc_can.c nc_can_vec3, and w restored in float32 arithmetic in its order,
    sqrtf(max(0, 1 - ((x*x + y*y) + z*z))) (computed in double from the unrounded signals, w differed from the
    firmware's in its last bits on most attitudes, and a replayed command now and then by a frame quantum)."""
    values = [db.decode_message(frame_id, data, decode_choices=False) for frame_id, data in payloads]
    own_p, own_v, att, opp_p, opp_v = values
    f32 = np.float32
    x, y, z = f32(att["QX"]), f32(att["QY"]), f32(att["QZ"])
    w2 = f32(1.0) - ((x * x + y * y) + z * z)
    w = np.sqrt(w2 if w2 > f32(0.0) else f32(0.0))
    return [float(f32(v)) for v in (own_p["PX"], own_p["PY"], own_p["PZ"], own_v["VX"], own_v["VY"], own_v["VZ"],
                                    w, x, y, z, opp_p["PX"], opp_p["PY"], opp_p["PZ"], opp_v["VX"], opp_v["VY"],
                                    opp_v["VZ"])]


def open_bus(interface: str, channel: str, timeout_s: float) -> can.BusABC:
    """The python-can bus, retried until the flight computer's end is up (it may start after us)."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            bus = can.Bus(interface=interface, channel=channel)
            break
        except (can.CanError, OSError, ValueError) as exc:
            if time.monotonic() > deadline:
                raise ValueError(f"cannot open CAN {interface} {channel!r} within {timeout_s} s: {exc}") from exc
            time.sleep(0.05)
    # python-can writes one frame per write(): without TCP_NODELAY Nagle's algorithm would hold the later
    # frames of a group back until the first is acknowledged (milliseconds on a loopback connection).
    sock = getattr(getattr(bus, "_ser", None), "_socket", None)
    if isinstance(sock, socket.socket):
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    return bus


class FcLinkProcess(process.Process):
    name = "fc_link"

    def __init__(self, args: argparse.Namespace) -> None:
        super().__init__(args.lcm_url)
        p = params_mod.load(args.params)
        self.min_interval_us = round(0.75 * p.firmware.control_period_s * 1e6)  # every other 200 Hz estimate
        self.db = frames.database()
        self.ids = {m.name: m.frame_id for m in self.db.messages}
        self.bus = open_bus(args.can_interface, args.can_channel, args.connect_timeout_s)
        self.link = frames.LinkStats()
        self.counters: dict[str, int] = {}
        self.evader: typing.Any = None
        self.supervisor: typing.Any = None
        self.request_seq_sent = -1
        self.last_control_s = 0.0
        self.last_input_utime = 0
        self.pending: dict[int, tuple[int, int, list[tuple[int, bytes]]]] = {}
        self.command: dict[str, float] | None = None
        self.fc_status: dict[str, float] | None = None
        self.sent_states = self.skipped_invalid = self.skipped_hold = self.send_errors = self.replies = 0
        self.skipped_stale_evader = self.skipped_coasting = 0
        self.coast_max_us = round(p.groundstation.flight_coast_max_s * 1e6)
        self.firmware_heartbeat_due = 0.0  # the next point of the relayed heartbeat's 10 Hz grid (monotonic s)
        self.link_drop_s, self.link_down_until, self.link_drops = args.link_drop_s, 0.0, 0
        signal.signal(signal.SIGUSR2, lambda *_: self.drop_link())
        self.lock = threading.Lock()
        self.detail = f"link {args.can_interface} {args.can_channel}"
        self.on("NC_ESTIMATE", self.on_estimate)
        self.on("NC_EVADER", self.on_evader)
        self.on("NC_SUPERVISOR_STATE", self.on_supervisor)
        self.rx = threading.Thread(target=self.receive_loop, name="can-rx", daemon=True)
        self.rx.start()

    # ---- ground -> flight computer ----
    def encode(self, name: str, values: dict[str, float]) -> tuple[int, bytes]:
        counter = self.counters.get(name, 0)
        self.counters[name] = counter + 1
        return self.ids[name], frames.encode(self.db, name, values, counter)

    def drop_link(self) -> None:
        self.link_down_until = time.monotonic() + self.link_drop_s
        self.link_drops += 1

    def send(self, frame_id: int, data: bytes) -> None:
        if time.monotonic() < self.link_down_until:
            return  # injected link loss: the frame never reaches the bus
        try:
            self.bus.send(can.Message(arbitration_id=frame_id, data=data, is_extended_id=False))
        except (can.CanError, OSError):
            self.send_errors += 1

    def send_control(self, request: int) -> None:
        sup = self.supervisor
        status = self.fc_status  # the firmware's latest: its token is the one an ARM or DISARM must echo
        token = int(status["ARM_TOKEN"]) if status else 0
        self.send(*self.encode("GS_CONTROL", {"REQUEST": request, "ARM_TOKEN": token,
                                              "SESSION_STATE": sup.state if sup else 0,
                                              "EPISODE": (sup.episode if sup else 0) % 65536,
                                              "HEARTBEAT": self.counters.get("GS_CONTROL", 0) % 256}))
        self.last_control_s = time.monotonic()

    def on_supervisor(self, msg: typing.Any) -> None:
        self.supervisor = msg
        if msg.request_seq != self.request_seq_sent:
            self.request_seq_sent = msg.request_seq
            self.send_control(msg.request)  # an event: sent once, so a failsafe is only left by a new arm

    def on_evader(self, msg: typing.Any) -> None:
        if not all(math.isfinite(x) for x in (*msg.position_m, *msg.velocity_m_s)):
            raise ValueError("non-finite evader state")
        self.evader = msg

    def on_estimate(self, msg: typing.Any) -> None:
        self.send_state(msg)
        # After the states (never delaying them), also while holding: the kill goes again in every one once killed.
        if time.monotonic() - self.last_control_s >= CONTROL_PERIOD_S:
            self.send_control(ss.REQUEST_KILL if self.supervisor is not None and self.supervisor.state == ss.KILLED
                              else ss.REQUEST_NONE)

    def send_state(self, msg: typing.Any) -> None:
        if msg.utime - self.last_input_utime < self.min_interval_us:
            return
        if not msg.valid or self.evader is None:
            self.skipped_invalid += 1  # the firmware sees its input go stale and fails safe on its own
            return
        if msg.utime - msg.last_mocap_utime > self.coast_max_us:  # a prediction, no longer a measurement
            self.skipped_coasting += 1
            return
        if process.utime_now() - self.evader.utime > EVADER_STALE_S * 1e6:
            self.skipped_stale_evader += 1
            return
        if self.supervisor is not None and self.supervisor.state in HOLDING:
            self.skipped_hold += 1
            return
        values = (*msg.position_m, *msg.velocity_m_s, *msg.quaternion_wxyz)
        if not all(math.isfinite(x) for x in values):
            raise ValueError("non-finite estimate")
        self.last_input_utime = msg.utime
        counter = self.counters.get("GS_OWN_POSITION", 0) % 256  # the five state frames share it
        payloads = [self.encode(name, values) for name, values in state_frames(msg, self.evader)]
        # The reply can arrive before the last send() returns: record what is pending first. The firmware echoes
        # the counter of the state each step flew on (FC_STATUS INPUT_COUNTER), which pairs reply and input even
        # when a late state meets a timer step.
        with self.lock:
            self.pending[counter % 128] = (msg.last_mocap_utime, process.utime_now(), payloads)
            while len(self.pending) > 8:
                self.pending.pop(next(iter(self.pending)))
        for payload in payloads:
            self.send(*payload)
        self.sent_states += 1

    # ---- flight computer -> ground ----
    def receive_loop(self) -> None:
        while not self._stop:
            try:
                frame = self.bus.recv(timeout=0.1)
            except (can.CanError, OSError):
                time.sleep(0.01)
                continue
            if frame is None:
                continue
            values = frames.decode(self.db, frame.arbitration_id, bytes(frame.data), self.link)
            if values is None:
                continue
            if frame.arbitration_id == self.ids["FC_COMMAND"]:
                self.command = values
            elif frame.arbitration_id == self.ids["FC_STATUS"]:
                self.fc_status = values
                self.publish_reply(values)

    def publish_reply(self, status: dict[str, float]) -> None:
        command, self.command = self.command, None
        if command is None:
            return
        with self.lock:  # None: a step on a state already answered (a timer step of the firmware)
            pending = self.pending.pop(int(status["INPUT_COUNTER"]), None)
        io = self.message("NC_POLICY_IO")
        if pending is not None:
            io.input_utime, io.sent_utime, sent = pending
            io.state = decoded_state(self.db, sent)
        io.command = [command["THRUST"], command["WX"], command["WY"], command["WZ"]]
        io.motors_enabled = bool(command["MOTORS_ENABLED"])
        io.mode, io.faults = int(status["MODE"]), int(status["FAULTS"])
        io.link_dropped = self.link.dropped + int(status["RX_DROPPED"])
        self.publish("NC_POLICY_IO", io)
        self.replies += 1
        now = time.monotonic()
        if now >= self.firmware_heartbeat_due:
            # On the grid, not "0.1 s since the last one": the 100 Hz replies land just after the 0.1 s mark half
            # of the time, which relayed the heartbeat every 0.1x s (9.5 Hz).
            self.firmware_heartbeat_due += 1.0 / process.HEARTBEAT_HZ
            if self.firmware_heartbeat_due <= now:  # the first, or after a silence: a new grid, no burst
                self.firmware_heartbeat_due = now + 1.0 / process.HEARTBEAT_HZ
            self.firmware_heartbeat(status)

    def firmware_heartbeat(self, status: dict[str, float]) -> None:
        mode = int(status["MODE"])
        hb = self.message("NC_HEARTBEAT", stream="firmware")
        hb.process, hb.pid = "firmware", 0
        hb.health = (process.HEALTH_FAILED if mode == ss.FC_KILLED or not status["SELFTEST_OK"] else
                     process.HEALTH_DEGRADED if mode in (ss.FC_FAILSAFE_LAND, ss.FC_MOTORS_OFF) else
                     process.HEALTH_OK)
        name = ss.FC_MODE_NAMES[mode] if 0 <= mode < len(ss.FC_MODE_NAMES) else f"mode {mode}"
        hb.detail = f"{name}, faults 0x{int(status['FAULTS']):02x}, heartbeat {int(status['HEARTBEAT'])}"
        hb.messages_dropped = int(status["RX_DROPPED"])
        self.publish("NC_HEARTBEAT", hb)

    def tick(self, now_s: float) -> None:
        self.detail = (f"{self.sent_states} states sent, {self.replies} replies, link dropped {self.link.dropped}, "
                       f"firmware {ss.FC_MODE_NAMES[int(self.fc_status['MODE'])] if self.fc_status else 'silent'}")
        self.health = process.HEALTH_OK if self.fc_status else process.HEALTH_DEGRADED

    tick_hz = 2.0

    def stats(self) -> dict[str, typing.Any]:
        self.rx.join(timeout=1.0)
        self.bus.shutdown()
        return {"states_sent": self.sent_states, "replies": self.replies, "skipped_invalid": self.skipped_invalid,
                "skipped_hold": self.skipped_hold, "skipped_stale_evader": self.skipped_stale_evader,
                "skipped_coasting": self.skipped_coasting, "link_drops_injected": self.link_drops,
                "send_errors": self.send_errors, "link": {k: v for k, v in vars(self.link).items()
                                                          if k not in ("last_counter", "stale_last")}}


def main(argv: list[str] | None = None) -> int:
    parser = process.base_parser(__doc__.splitlines()[0])
    parser.add_argument("--can-interface", default="serial", help="python-can interface (default: %(default)s)")
    parser.add_argument("--can-channel", default="socket://127.0.0.1:29536",
                        help="python-can channel (default: %(default)s)")
    parser.add_argument("--connect-timeout-s", type=float, default=20.0)
    parser.add_argument("--link-drop-s", type=float, default=0.1, help="length of an injected link loss (SIGUSR2)")
    return process.main_of(FcLinkProcess, parser, argv)


if __name__ == "__main__":
    raise SystemExit(main())
