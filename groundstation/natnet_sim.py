"""A NatNet server standing in for OptiTrack Motive (tests and lab dry runs of the NatNet mocap source).

It answers the command port as Motive does (NAT_CONNECT -> NAT_SERVERINFO with its NatNet version and
high-resolution clock frequency; NAT_REQUEST_MODELDEF -> NAT_MODELDEF describing the marker sets and rigid
bodies it streams; NAT_REQUEST_FRAMEOFDATA -> the latest frame; NAT_REQUEST "Bitstream" -> NAT_RESPONSE
"Bitstream,X.Y.0.0"; NAT_KEEPALIVE and NAT_DISCONNECT: no answer; any other request -> NAT_UNRECOGNIZED_REQUEST).
Requests are read as Motive reads the SDK's own clients' (codec.decode_request: the Python client's NUL beyond
the header's byte count is accepted); other malformed ones are counted and dropped. It multicasts
NAT_FRAMEOFDATA on 239.255.42.99:1511 (Y-up like Motive unless --up-axis z), packed by codec.encode_frame, in
one of two modes:

- --from-truth: one frame per NC_VEHICLE_TRUTH message, rigid body 1 = the pursuer at its true pose, captured at
  the truth's utime and transmitted --latency-s later (the transmit - mid-exposure stamps say so), with optional
  position noise (--position-noise-m) and occlusions (--dropout-probability: the body is sent with tracking
  invalid, as Motive does);
- --synthetic: at --rate-hz, body 1 on a horizontal circle (--circle-radius-m around --circle-centre, one turn
  per --circle-period-s, yawed along its path) as a function of the frame number, and body 2 fixed at
  STATIC_BODY_ENU; each frame's mid-exposure is --latency-s before its transmission.

Every frame also carries what Motive sends besides rigid bodies: a marker set per body and the 'all' set, and the
bodies' labelled markers (4.1: an empty asset section), so a client must skip them. Latency, rate and noise
default to [groundstation] in params.toml; the clock runs at --clock-frequency ticks/s (10 MHz, Windows' usual
QueryPerformanceCounter rate) on CLOCK_REALTIME, so mid-exposure stamps are capture times.
"""

from __future__ import annotations

import argparse
import collections
import math
import socket
import typing

import numpy as np

from netcatch import params as params_mod
from netcatch.groundstation import natnet, process
from netcatch.groundstation import natnet_codec as codec

PURSUER_BODY_ID = 1
STATIC_BODY_ID = 2
STATIC_BODY_ENU = (1.0, 2.0, 0.5)
MARKER_OFFSETS_M = ((0.06, 0.0, 0.0), (-0.06, 0.0, 0.0), (0.0, 0.08, 0.0), (0.0, -0.04, 0.03))
# The Motive release of each NatNet version (server info's application version).
MOTIVE_VERSIONS = {(3, 0): (2, 0, 0, 0), (3, 1): (2, 1, 0, 0), (4, 0): (3, 0, 0, 0), (4, 1): (3, 1, 0, 0)}
# natnet_sim's command counters, by request.
REQUEST_NAMES = {codec.NAT_CONNECT: "connect", codec.NAT_REQUEST: "request",
                 codec.NAT_REQUEST_MODELDEF: "modeldef", codec.NAT_REQUEST_FRAMEOFDATA: "frame",
                 codec.NAT_KEEPALIVE: "keepalive", codec.NAT_DISCONNECT: "disconnect"}


def body_name(body_id: int) -> str:
    return f"body_{body_id}"


def marker_name(index: int) -> str:
    return f"Marker{index + 1}"


def descriptions(body_ids: typing.Sequence[int]) -> list[codec.MarkerSetDescription | codec.RigidBodyDescription]:
    """What Motive describes for the frames natnet_sim sends: a marker set per body and 'all' (in the frames'
    order), then the rigid bodies with their markers (positions in the body's frame, passive)."""
    names = [marker_name(i) for i in range(len(MARKER_OFFSETS_M))]
    out: list[codec.MarkerSetDescription | codec.RigidBodyDescription] = [
        codec.MarkerSetDescription(body_name(b), list(names)) for b in body_ids]
    out.append(codec.MarkerSetDescription("all", [f"{body_name(b)}_{n}" for b in body_ids for n in names]))
    out += [codec.RigidBodyDescription(body_name(b), b, [(typing.cast(codec.Vec3, off), 0, n)
                                                         for off, n in zip(MARKER_OFFSETS_M, names, strict=True)])
            for b in body_ids]
    return out


def rotate(q_xyzw: typing.Sequence[float], v: typing.Sequence[float]) -> codec.Vec3:
    """v turned by the unit quaternion (x, y, z, w): a marker's offset in its body's frame -> in the world's."""
    x, y, z, w = (float(c) for c in q_xyzw)
    tx, ty, tz = 2.0 * (y * v[2] - z * v[1]), 2.0 * (z * v[0] - x * v[2]), 2.0 * (x * v[1] - y * v[0])
    return (v[0] + w * tx + y * tz - z * ty, v[1] + w * ty + z * tx - x * tz, v[2] + w * tz + x * ty - y * tx)


def circle_pose(frame_number: int, rate_hz: float, centre: typing.Sequence[float], radius_m: float,
                period_s: float) -> tuple[tuple[float, float, float], tuple[float, float, float, float]]:
    """The synthetic body's ENU position and (w, x, y, z) attitude at a frame: angle 2 pi n / (rate period)."""
    angle = 2.0 * math.pi * frame_number / (rate_hz * period_s)
    position = (centre[0] + radius_m * math.cos(angle), centre[1] + radius_m * math.sin(angle), centre[2])
    yaw = angle + 0.5 * math.pi  # along the path (counter-clockwise seen from above)
    return position, (math.cos(0.5 * yaw), 0.0, 0.0, math.sin(0.5 * yaw))


class NatNetSim(process.Process):
    name = "natnet_sim"

    def __init__(self, args: argparse.Namespace) -> None:
        super().__init__(args.lcm_url)
        g = params_mod.load(args.params).groundstation
        self.version = codec.parse_version(args.natnet_version)
        self.rate_hz = g.mocap_rate_hz if args.rate_hz is None else args.rate_hz
        self.latency_s = g.mocap_latency_s if args.latency_s is None else args.latency_s
        self.noise_m = args.position_noise_m
        self.dropout_probability = args.dropout_probability
        self.clock_frequency = args.clock_frequency
        if not 0 < self.rate_hz <= 2000:
            raise ValueError(f"--rate-hz {self.rate_hz} is out of range")
        if not 0 <= self.latency_s < 1.0:
            raise ValueError(f"--latency-s {self.latency_s} is out of range")
        if not (self.noise_m >= 0 and 0 <= self.dropout_probability < 1 and self.clock_frequency > 0):
            raise ValueError("--position-noise-m, --dropout-probability and --clock-frequency: out of range")
        if args.circle_radius_m < 0 or args.circle_period_s <= 0:
            raise ValueError("--circle-radius-m must not be negative and --circle-period-s must be positive")
        self.up_axis = args.up_axis
        self.centre, self.radius_m, self.period_s = args.circle_centre, args.circle_radius_m, args.circle_period_s
        self.group = natnet.check_address(args.multicast_group, "--multicast-group")
        self.data_port = natnet.check_port(args.data_port, "--data-port")
        local = natnet.check_address(args.local_address, "--local-address") if args.local_address else ""
        natnet.check_port(args.command_port, "--command-port")
        try:
            self.data_socket = natnet.multicast_sender(local, args.multicast_ttl)
            self.command_socket = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self.command_socket.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            self.command_socket.bind((natnet.check_address(args.server_address, "--server-address"),
                                      args.command_port))
            self.command_socket.setblocking(False)
        except OSError as exc:
            raise ValueError(f"cannot open the NatNet sockets: {exc}") from None
        self.server_info = codec.ServerInfo(
            "Motive (netcatch natnet_sim)", MOTIVE_VERSIONS[self.version], (*self.version, 0, 0),
            round(self.clock_frequency), self.data_port, True, self.group)
        self.rng = np.random.default_rng(args.seed)
        self.synthetic = args.synthetic
        self.descriptions = descriptions([PURSUER_BODY_ID, STATIC_BODY_ID] if self.synthetic else [PURSUER_BODY_ID])
        self.frame_number = 0
        self.start_utime = process.utime_now()
        self.last_packet = b""
        self.frames_sent = self.send_errors = 0
        self.commands: collections.Counter[str] = collections.Counter()
        if self.synthetic:
            self.tick_hz = self.rate_hz
            self.detail = f"synthetic circle, NatNet {self.version[0]}.{self.version[1]}"
        else:
            self.on("NC_VEHICLE_TRUTH", self.on_truth)
            self.detail = "waiting for the vehicle"

    def ticks(self, utime: int) -> int:
        """CLOCK_REALTIME microseconds -> this server's high-resolution clock ticks."""
        return utime * round(self.clock_frequency) // 1_000_000

    # ---- frames ----
    def body(self, body_id: int, position_enu: typing.Sequence[float], q_wxyz: typing.Sequence[float],
             valid: bool = True) -> codec.RigidBody:
        if self.up_axis == "y":
            position, q = codec.enu_to_yup_position(position_enu), codec.enu_to_yup_quaternion(q_wxyz)
        else:
            position, q = tuple(map(float, position_enu)), (*map(float, q_wxyz[1:]), float(q_wxyz[0]))
        return codec.RigidBody(body_id, typing.cast(codec.Vec3, position),
                                typing.cast(tuple[float, float, float, float], q), 0.0004, 0x01 if valid else 0)

    def frame(self, bodies: list[codec.RigidBody], capture_utime: int) -> codec.Frame:
        frame = codec.Frame(self.frame_number, bodies)
        every: list[codec.Vec3] = []
        for rb in bodies:
            offsets = [rotate(rb.quaternion_xyzw, off) for off in MARKER_OFFSETS_M]  # the description's, turned
            markers = [typing.cast(codec.Vec3, tuple(p + o for p, o in zip(rb.position, off, strict=True)))
                       for off in offsets]
            frame.marker_sets.append((body_name(rb.body_id), markers))
            frame.labeled_markers += [codec.Marker((rb.body_id << 16) | (i + 1), m, 0.014, 0x08, 0.0002)
                                      for i, m in enumerate(markers)]
            every += markers
        frame.marker_sets.append(("all", every))
        frame.timestamp = (capture_utime - self.start_utime) * 1e-6
        frame.stamp_camera_mid_exposure = self.ticks(capture_utime)
        return frame

    def transmit(self, frame: codec.Frame, relative_mid_exposure: bool = False) -> None:
        """Encode, then stamp the transmit time (and, --synthetic, the mid-exposure latency_s before it) at the
        last moment, as a server does."""
        packet = codec.encode_frame(frame, self.version)
        now = self.ticks(process.utime_now())
        mid = now - round(self.latency_s * self.clock_frequency) if relative_mid_exposure \
            else frame.stamp_camera_mid_exposure
        frame.stamp_camera_mid_exposure, frame.stamp_transmit = mid, max(now, mid)
        frame.stamp_data_received = (mid + frame.stamp_transmit) // 2
        self.last_packet = codec.restamp(packet, self.version, mid, frame.stamp_data_received, frame.stamp_transmit)
        try:
            self.data_socket.sendto(self.last_packet, (self.group, self.data_port))
            self.frames_sent += 1
        except OSError as exc:  # e.g. no multicast route: counted, retried with the next frame
            self.send_errors += 1
            self.detail = f"sending to {self.group}:{self.data_port} failed: {exc}"

    def tick(self, now_s: float) -> None:
        """--synthetic: one frame, its mid-exposure latency_s before now."""
        self.frame_number += 1
        now = process.utime_now()
        position, q = circle_pose(self.frame_number, self.rate_hz, self.centre, self.radius_m, self.period_s)
        bodies = [self.body(PURSUER_BODY_ID, position, q), self.body(STATIC_BODY_ID, STATIC_BODY_ENU, (1, 0, 0, 0))]
        frame = self.frame(bodies, now)
        frame.timestamp = self.frame_number / self.rate_hz
        self.transmit(frame, relative_mid_exposure=True)

    def on_truth(self, truth: typing.Any) -> None:
        self.frame_number += 1
        position = np.asarray(truth.position_m, np.float64)
        if self.noise_m > 0:
            position = position + self.rng.normal(0.0, self.noise_m, 3)
        valid = bool(np.all(np.isfinite(position))) and self.rng.random() >= self.dropout_probability
        frame = self.frame([self.body(PURSUER_BODY_ID, position, truth.quaternion_wxyz, valid)], truth.utime)
        self.send_later(truth.utime + round(self.latency_s * 1e6), frame)
        self.poll(0.0)

    # ---- commands ----
    def reply(self, message_id: int, payload: bytes) -> bytes | None:
        """Motive's answer to one request (None: none is sent; b"": unrecognized)."""
        if message_id == codec.NAT_CONNECT:
            return codec.encode_server_info(self.server_info)
        if message_id == codec.NAT_REQUEST_MODELDEF:
            return codec.encode_modeldef(self.descriptions, self.version)
        if message_id == codec.NAT_REQUEST_FRAMEOFDATA:  # the latest frame; before the first, an empty one
            return self.last_packet or codec.encode_frame(codec.Frame(self.frame_number), self.version)
        if message_id in (codec.NAT_KEEPALIVE, codec.NAT_DISCONNECT):
            return None
        if message_id == codec.NAT_REQUEST and payload.split(b"\0", 1)[0].strip().lower() == b"bitstream":
            return codec.encode_response(f"Bitstream,{self.version[0]}.{self.version[1]}.0.0")
        return b""

    def answer(self, packet: bytes, address: tuple[str, int]) -> None:
        try:
            message_id, payload = codec.decode_request(packet)
        except codec.NatNetError:
            self.commands["malformed"] += 1
            return
        out = self.reply(message_id, payload)
        if out == b"":
            self.commands["unrecognized"] += 1
            out = codec.message(codec.NAT_UNRECOGNIZED_REQUEST)
        else:
            self.commands[REQUEST_NAMES[message_id]] += 1
        if out:
            try:
                self.command_socket.sendto(out, address)
            except OSError:
                self.send_errors += 1

    def fileno_extra(self) -> list[int]:
        return [self.command_socket.fileno()]

    def poll(self, now_s: float) -> None:
        while True:
            try:
                packet, address = self.command_socket.recvfrom(codec.MAX_PACKET_BYTES + 1)
            except (BlockingIOError, InterruptedError):
                break
            self.answer(packet, address)
        for frame in self.due():
            self.transmit(frame)
        if self.frames_sent and not self.send_errors:
            self.detail = (f"NatNet {self.version[0]}.{self.version[1]} to {self.group}:{self.data_port}, "
                           f"{self.frames_sent} frames" + (" (synthetic)" if self.synthetic else ""))

    def stats(self) -> dict[str, typing.Any]:
        return {"frames_sent": self.frames_sent, "send_errors": self.send_errors, "commands": dict(self.commands),
                "natnet_version": f"{self.version[0]}.{self.version[1]}", "latency_s": self.latency_s,
                "clock_frequency": self.clock_frequency}


def build_parser() -> argparse.ArgumentParser:
    parser = process.base_parser(__doc__.splitlines()[0])
    natnet.add_network_options(parser, "127.0.0.1")
    mode = parser.add_mutually_exclusive_group(required=True)
    mode.add_argument("--from-truth", action="store_true", help="one frame per NC_VEHICLE_TRUTH (body 1)")
    mode.add_argument("--synthetic", action="store_true", help="a circle at --rate-hz, no vehicle needed")
    parser.add_argument("--natnet-version", default="4.1", metavar="X.Y", help="default: %(default)s")
    parser.add_argument("--clock-frequency", type=float, default=10_000_000.0, metavar="HZ",
                        help="high-resolution clock ticks per second (default: %(default)s)")
    parser.add_argument("--latency-s", type=float, default=None,
                        help="mid-exposure to transmit (default: groundstation.mocap_latency_s)")
    parser.add_argument("--rate-hz", type=float, default=None, help="--synthetic frame rate "
                        "(default: groundstation.mocap_rate_hz)")
    parser.add_argument("--position-noise-m", type=float, default=0.0, help="--from-truth noise (default 0)")
    parser.add_argument("--dropout-probability", type=float, default=0.0,
                        help="--from-truth: chance a frame has the body untracked (default 0)")
    parser.add_argument("--up-axis", choices=("y", "z"), default="y", help="default: %(default)s, like Motive")
    parser.add_argument("--circle-centre", type=float, nargs=3, default=(0.0, 0.0, 1.5), metavar=("X", "Y", "Z"))
    parser.add_argument("--circle-radius-m", type=float, default=1.0)
    parser.add_argument("--circle-period-s", type=float, default=4.0)
    parser.add_argument("--multicast-ttl", type=int, default=0,
                        help="0 keeps the stream on this machine (default); 1 for a client on the LAN")
    parser.add_argument("--seed", type=int, default=0)
    return parser


def main(argv: list[str] | None = None) -> int:
    return process.main_of(NatNetSim, build_parser(), argv)


if __name__ == "__main__":
    raise SystemExit(main())
