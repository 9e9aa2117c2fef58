"""The mocap process, NatNet source: an OptiTrack Motive client (NatNet over UDP) publishing NC_MOCAP.

It asks the server at --server-address (command port 1510, unicast) for its server info (NAT_CONNECT ->
NAT_SERVERINFO: application name and version, NatNet version, high-resolution clock frequency), joins the data
multicast group (239.255.42.99:1511 by default) and turns every NAT_FRAMEOFDATA packet into one NC_MOCAP frame:
every rigid body (id, position, quaternion, tracking valid = params bit 0x01), the frame number, and the frame's
latency as the server reports it, transmit - camera mid-exposure (high-resolution clock ticks over the clock
frequency). utime = the capture time on our clock: the kernel's receive timestamp of the packet minus that
latency (network transit from Motive to us is not in it). Marker sets, unlabelled and labelled markers,
skeletons, assets, force plates and devices are skipped by their counts.

NatNet versions and coordinates: groundstation/natnet_codec.py (the packets' layouts, their encoding
and decoding; natnet_sim.py, the Motive stand-in, uses it too). Only multicast streaming is supported (Motive's
default), not unicast.

Malformed, truncated and unknown-version packets are counted by reason and dropped (FrameDecoder); the heartbeat
detail names the server, its NatNet version, the frame rate and the drops; the exit JSON holds every counter.
SIGUSR2 / --dropout-at inject an outage like the simulated source's (the launcher's --inject mocap-dropout).
"""

from __future__ import annotations

import argparse
import collections
import math
import signal
import socket
import struct
import sys
import time
import typing

from netcatch.groundstation import process
from netcatch.groundstation.natnet_codec import (
    COMMAND_PORT,
    DATA_PORT,
    MAX_PACKET_BYTES,
    MULTICAST_GROUP,
    NAT_SERVERINFO,
    SUPPORTED_VERSIONS,
    FrameDecoder,
    NatNetError,
    ServerInfo,
    decode_header,
    decode_server_info,
    encode_connect,
    parse_version,
    to_world,
)

# ---- sockets (shared with natnet_sim) ----
SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35 if sys.platform.startswith("linux") else None)


def multicast_receiver(group: str, port: int, local_address: str = "") -> socket.socket:
    """A non-blocking UDP socket on `port` that has joined `group` on the interface of `local_address` (any when
    empty), asking for kernel receive timestamps where the platform has them."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM, socket.IPPROTO_UDP)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    if hasattr(socket, "SO_REUSEPORT"):
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
    s.bind((group if sys.platform.startswith("linux") else "", port))  # Linux: only this group's datagrams
    mreq = socket.inet_aton(group) + socket.inet_aton(local_address or "0.0.0.0")
    s.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, mreq)
    if SO_TIMESTAMPNS is not None:
        try:
            s.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
        except OSError:
            pass
    s.setblocking(False)
    return s


def multicast_sender(local_address: str = "", ttl: int = 1) -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM, socket.IPPROTO_UDP)
    s.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, ttl)
    s.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, 1)
    if local_address:
        s.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton(local_address))
    s.setblocking(False)
    return s


def receive(s: socket.socket) -> tuple[bytes, int] | None:
    """One datagram and its receive time (utime: the kernel's timestamp, else now), or None when none waits."""
    try:
        data, ancillary, _, _ = s.recvmsg(MAX_PACKET_BYTES + 1, socket.CMSG_SPACE(16))
    except (BlockingIOError, InterruptedError, ConnectionRefusedError):  # (an ICMP error is no datagram)
        return None
    for level, kind, value in ancillary:
        if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS and len(value) >= 16:
            sec, nsec = struct.unpack_from("<qq", value)
            return data, sec * 1_000_000 + nsec // 1000
    return data, process.utime_now()


def check_address(text: str, what: str) -> str:
    try:
        socket.inet_aton(text)
    except OSError:
        raise ValueError(f"{what} {text!r} is not an IPv4 address") from None
    return text


def check_port(port: int, what: str) -> int:
    if not 0 < port < 65536:
        raise ValueError(f"{what} {port} is not a UDP port")
    return port


class Outage:
    """An injected mocap outage (SIGUSR2 from its arrival, or --dropout-at S after start), --dropout-s long."""

    def __init__(self, at_s: float | None, length_s: float) -> None:
        self.t0 = time.monotonic()
        self.length_s = length_s
        self.window = None if at_s is None else (self.t0 + at_s, self.t0 + at_s + length_s)
        self.frames = 0

    def start(self) -> None:
        now = time.monotonic()
        self.window = (now, now + self.length_s)

    def drops(self) -> bool:
        if self.window is not None and self.window[0] <= time.monotonic() < self.window[1]:
            self.frames += 1
            return True
        return False


# ---- the process ----
class NatNetClient(process.Process):
    name = "mocap"
    tick_hz = 10.0  # connection retries, the frame-rate figure, health
    CONNECT_RETRY_S = 0.25
    STALE_S = 0.5
    RECONNECT_S = 2.0
    REORDER_FRAMES = 10  # a frame number at most this far behind the last one (within STALE_S) is a late datagram

    def __init__(self, args: argparse.Namespace) -> None:
        super().__init__(args.lcm_url)
        self.server_address = check_address(args.server_address, "--server-address")
        local = check_address(args.local_address, "--local-address") if args.local_address else ""
        group = check_address(args.multicast_group, "--multicast-group")
        if (socket.inet_aton(group)[0] & 0xF0) != 0xE0:
            raise ValueError(f"--multicast-group {group} is not a multicast address")
        self.command_port = check_port(args.command_port, "--command-port")
        self.data_port = check_port(args.data_port, "--data-port")
        self.forced_version = parse_version(args.natnet_version) if args.natnet_version else None
        if args.clock_frequency is not None and not args.clock_frequency > 0:
            raise ValueError(f"--clock-frequency {args.clock_frequency} must be positive")
        self.forced_clock = args.clock_frequency
        if args.dropout_s < 0:
            raise ValueError("--dropout-s must not be negative")
        self.up_axis = args.up_axis
        self.decoder = FrameDecoder(self.forced_version)
        self.server: ServerInfo | None = None
        try:
            self.data_socket = multicast_receiver(group, self.data_port, local)
            self.command_socket = socket.socket(socket.AF_INET, socket.SOCK_DGRAM, socket.IPPROTO_UDP)
            self.command_socket.bind((local or "0.0.0.0", 0))
            self.command_socket.setblocking(False)
        except OSError as exc:
            raise ValueError(f"cannot join {group}:{self.data_port}{' on ' + local if local else ''}: {exc}") \
                from None
        self.outage = Outage(args.dropout_at, args.dropout_s)
        signal.signal(signal.SIGUSR2, lambda *_: self.outage.start())
        self.connects_sent = self.commands_received = self.commands_malformed = 0
        self.frames_published = self.latency_unknown = self.frame_gaps = self.out_of_order = 0
        self.restarts = self.size_mismatches = 0
        self.last_frame_number: int | None = None
        self.last_frame_s = -math.inf
        self.last_connect_s = -math.inf
        self.rate_window: tuple[float, int] = (time.monotonic(), 0)
        self.frames_per_s = 0.0
        self.latencies: collections.deque[float] = collections.deque(maxlen=2000)
        self.detail = f"asking {self.server_address}:{self.command_port} for its server info"
        self.health = process.HEALTH_DEGRADED
        self.send_connect(time.monotonic())

    # ---- the command channel ----
    def send_connect(self, now_s: float) -> None:
        try:
            self.command_socket.sendto(encode_connect(self.forced_version), (self.server_address, self.command_port))
            self.connects_sent += 1
        except OSError as exc:  # no route yet: retried
            self.detail = f"NAT_CONNECT to {self.server_address}:{self.command_port} failed: {exc}"
        self.last_connect_s = now_s

    def on_command(self, packet: bytes) -> None:
        self.commands_received += 1
        try:
            message_id, _ = decode_header(packet)
            if message_id != NAT_SERVERINFO:
                return  # responses, model definitions, message strings: nothing this client needs
            info = decode_server_info(packet)
        except NatNetError:
            self.commands_malformed += 1
            return
        self.server = info
        if self.forced_version is None:
            self.decoder.version = info.version  # an unsupported one: its frames are counted unknown_version

    @property
    def clock_frequency(self) -> float:
        if self.forced_clock is not None:
            return float(self.forced_clock)
        return float(self.server.clock_frequency or 0) if self.server else 0.0

    # ---- frames ----
    def on_frame(self, packet: bytes, rx_utime: int, now_s: float) -> None:
        frame = self.decoder.decode(packet)
        if frame is None:
            return
        self.size_mismatches += frame.size_mismatches
        last = self.last_frame_number
        if last is not None:
            behind = last - frame.frame_number
            if 0 <= behind <= self.REORDER_FRAMES and now_s - self.last_frame_s < self.STALE_S:
                self.out_of_order += 1  # a duplicate or a late datagram: the newer frame is already out
                return
            if behind < 0:
                self.frame_gaps += -behind - 1
            else:
                self.restarts += 1  # Motive restarted its frame counter (new take, playback loop, restart)
        self.last_frame_number = frame.frame_number
        self.last_frame_s = now_s
        if self.outage.drops():
            return
        latency = frame.latency_s(self.clock_frequency)
        if latency is None:
            self.latency_unknown += 1
            latency = 0.0
        else:
            self.latencies.append(latency)
        msg = self.message("NC_MOCAP")
        msg.utime = rx_utime - round(latency * 1e6)
        msg.frame_number, msg.latency_s = frame.frame_number, latency
        msg.num_bodies = len(frame.rigid_bodies)
        msg.body_id, msg.position_m, msg.quaternion_wxyz, msg.tracking_valid = [], [], [], []
        for rb in frame.rigid_bodies:
            position, q, valid = to_world(rb, self.up_axis)
            msg.body_id.append(rb.body_id)
            msg.position_m.append(list(position))
            msg.quaternion_wxyz.append(list(q))
            msg.tracking_valid.append(valid)
        self.publish("NC_MOCAP", msg)
        self.frames_published += 1

    # ---- the loop ----
    def fileno_extra(self) -> list[int]:
        return [self.data_socket.fileno(), self.command_socket.fileno()]

    def poll(self, now_s: float) -> None:
        while (got := receive(self.command_socket)) is not None:
            self.on_command(got[0])
        while (got := receive(self.data_socket)) is not None:
            self.on_frame(got[0], got[1], now_s)

    def tick(self, now_s: float) -> None:
        if self.server is None and now_s - self.last_connect_s >= self.CONNECT_RETRY_S:
            self.send_connect(now_s)
        elif now_s - self.last_frame_s > self.RECONNECT_S and now_s - self.last_connect_s >= self.RECONNECT_S:
            self.send_connect(now_s)  # a silent server may have restarted (perhaps with another version): ask again
        t0, n0 = self.rate_window
        if now_s - t0 >= 1.0:
            self.frames_per_s = (self.decoder.frames - n0) / (now_s - t0)
            self.rate_window = (now_s, self.decoder.frames)
        fresh = now_s - self.last_frame_s < self.STALE_S
        self.health = process.HEALTH_OK if fresh and self.decoder.version is not None else process.HEALTH_DEGRADED
        if self.server is not None:
            server = f"{self.server.name} {'.'.join(map(str, self.server.app_version))}"
        else:
            server = f"no answer from {self.server_address}:{self.command_port}"
        v = self.decoder.version
        version = "NatNet ?" if v is None else f"NatNet {v[0]}.{v[1]}" + (" (forced)" if self.forced_version else "")
        self.detail = (f"{server}, {version}, {self.frames_per_s:.1f} frames/s, {self.decoder.dropped_total} "
                       f"dropped" + (f" (last: {self.decoder.last_error})" if self.decoder.dropped_total else "")
                       + (f", {self.outage.frames} in outages" if self.outage.frames else "")
                       + (", latency unknown (no clock frequency)" if self.clock_frequency <= 0 else ""))

    @property
    def messages_dropped(self) -> int:
        return super().messages_dropped + self.decoder.dropped_total + self.commands_malformed

    def stats(self) -> dict[str, typing.Any]:
        lat = sorted(self.latencies)
        return {
            "server": None if self.server is None else {
                "name": self.server.name, "app_version": ".".join(map(str, self.server.app_version)),
                "natnet_version": ".".join(map(str, self.server.natnet_version)),
                "clock_frequency": self.server.clock_frequency},
            "natnet_version": None if self.decoder.version is None else ".".join(map(str, self.decoder.version)),
            "frames_received": self.decoder.frames, "frames_published": self.frames_published,
            "packets_dropped": dict(self.decoder.dropped), "frames_in_outages": self.outage.frames,
            "frame_gaps": self.frame_gaps, "out_of_order": self.out_of_order, "restarts": self.restarts,
            "latency_unknown": self.latency_unknown, "section_size_mismatches": self.size_mismatches,
            "latency_ms": None if not lat else {"median": 1e3 * lat[len(lat) // 2], "max": 1e3 * lat[-1]},
            "frames_per_s": round(self.frames_per_s, 2), "connects_sent": self.connects_sent,
            "commands_received": self.commands_received, "commands_malformed": self.commands_malformed}


def add_network_options(parser: argparse.ArgumentParser, server_default: str) -> None:
    parser.add_argument("--server-address", default=server_default,
                        help="the NatNet server (Motive) address (default: %(default)s)")
    parser.add_argument("--local-address", default="",
                        help="this machine's address on the mocap network (default: any interface)")
    parser.add_argument("--multicast-group", default=MULTICAST_GROUP, help="data group (default: %(default)s)")
    parser.add_argument("--command-port", type=int, default=COMMAND_PORT, help="default: %(default)s")
    parser.add_argument("--data-port", type=int, default=DATA_PORT, help="default: %(default)s")


def main(argv: list[str] | None = None) -> int:
    parser = process.base_parser(__doc__.splitlines()[0])
    add_network_options(parser, "127.0.0.1")
    parser.add_argument("--natnet-version", default=None, metavar="X.Y",
                        help="parse frames as this NatNet version whatever the server says (or when it does not "
                             "answer); one of " + ", ".join(f"{a}.{b}" for a, b in SUPPORTED_VERSIONS))
    parser.add_argument("--clock-frequency", type=float, default=None, metavar="HZ",
                        help="the server's high-resolution clock frequency (default: from its server info)")
    parser.add_argument("--up-axis", choices=("y", "z"), default="y",
                        help="the up axis Motive streams (default y: mapped to ENU as (x, -z, y))")
    parser.add_argument("--dropout-at", type=float, default=None, metavar="S",
                        help="inject one outage S seconds after start")
    parser.add_argument("--dropout-s", type=float, default=0.2, metavar="D", help="its length (default 0.2 s)")
    return process.main_of(NatNetClient, parser, argv)


if __name__ == "__main__":
    raise SystemExit(main())
