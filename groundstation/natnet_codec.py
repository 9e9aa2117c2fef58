"""NatNet, the protocol of OptiTrack Motive's streaming (the mocap process's source, groundstation/natnet.py, and the
Motive stand-in, groundstation/natnet_sim.py): the packets' layouts, their encoding and decoding, and Motive's
coordinates mapped to ours. No sockets here.

NatNet versions: 3.0, 3.1, 4.0 and 4.1 (SUPPORTED_VERSIONS), the data layouts of the SDK's PacketClient sample:
3.x/4.0 without section sizes; 4.1 with a byte count after every section's count, the asset section (Motive 3.1)
and the precision timestamp. A 4.0 frame is the 3.1 layout: the SDK 4.0 PacketClient.cpp reads no precision
timestamp (its sFrameOfMocapData has none), the SDK 4.1 one reads it only where
"((major == 4) && (minor > 0)) || (major > 4) || (major == 0)"; a 4.0 frame carrying one (what PyPI natnetsdk 4.1.1's
`if major >= 4` expects, against its own "4.1 and later" comment) is not what Motive sends and is counted
malformed. Other versions are counted and dropped (unless forced with --natnet-version). Only multicast
streaming is supported (Motive's default), not unicast.

Coordinates: Motive streams Y-up by default (right-handed: x, y up, z); our world is ENU z-up. --up-axis y (the
default) maps p_enu = (x, -z, y), a +90 degree rotation about x; rigid-body orientations get the same rotation on
both sides (q_enu = r q r*, i.e. (w, x, y, z) -> (w, x, -z, y)), which assumes the rigid body was created level
with its local axes along Motive's (the Motive default). --up-axis z: Motive set to stream Z-up, no mapping.

Malformed, truncated and unknown-version packets raise NatNetError; FrameDecoder counts them by reason.
"""

from __future__ import annotations

import collections
import math
import socket
import struct
import typing
from dataclasses import dataclass, field

# ---- the protocol ----
NAT_CONNECT, NAT_SERVERINFO, NAT_REQUEST, NAT_RESPONSE = 0, 1, 2, 3
NAT_REQUEST_MODELDEF, NAT_MODELDEF, NAT_REQUEST_FRAMEOFDATA, NAT_FRAMEOFDATA = 4, 5, 6, 7
NAT_MESSAGESTRING, NAT_DISCONNECT, NAT_KEEPALIVE, NAT_UNRECOGNIZED_REQUEST = 8, 9, 10, 100

MULTICAST_GROUP = "239.255.42.99"
COMMAND_PORT = 1510
DATA_PORT = 1511
MAX_PACKET_BYTES = 65535  # one UDP datagram

Version = tuple[int, int]
SUPPORTED_VERSIONS: tuple[Version, ...] = ((3, 0), (3, 1), (4, 0), (4, 1))
Vec3 = tuple[float, float, float]

RIGID_BODY_BYTES = 38  # id i32, position 3 f32, quaternion 4 f32, mean error f32, params i16
MARKER_BYTES = 26  # id i32, position 3 f32, size f32, params i16, residual f32 (labelled and asset markers)
PRECISION_BYTES = 8  # precision timestamp seconds u32, fractional u32
EOD_BYTES = 4  # the terminating 0 after the params

_HEADER = struct.Struct("<HH")
_RIGID_BODY = struct.Struct("<i3f4ffh")
_MARKER = struct.Struct("<i3ffhf")
_SUFFIX = struct.Struct("<IIdQQQ")
_I32 = struct.Struct("<i")
_PRECISION = struct.Struct("<II")
_PARAMS = struct.Struct("<h")


class NatNetError(ValueError):
    """A packet that cannot be used; `reason` is the counter it goes to."""

    def __init__(self, reason: str, message: str) -> None:
        super().__init__(message)
        self.reason = reason


def parse_version(text: str) -> Version:
    """'4.1' (or '4.1.0.0') -> (4, 1); a version outside SUPPORTED_VERSIONS is a ValueError."""
    try:
        parts = tuple(int(p) for p in text.split("."))
    except ValueError:
        parts = ()
    if len(parts) < 2 or parts[:2] not in SUPPORTED_VERSIONS:
        raise ValueError(f"NatNet version {text!r} is not one of "
                         f"{', '.join(f'{a}.{b}' for a, b in SUPPORTED_VERSIONS)}")
    return parts[0], parts[1]


def has_section_sizes(version: Version) -> bool:
    return version >= (4, 1)


def has_precision_timestamp(version: Version) -> bool:
    """NatNet 4.1 on: the SDK 4.1 PacketClient.cpp's UnpackFrameSuffixData reads it where
    "((major == 4) && (minor > 0)) || (major > 4) || (major == 0)"; the SDK 4.0 one never does."""
    return version >= (4, 1)


# ---- frame contents ----
@dataclass
class RigidBody:
    body_id: int
    position: Vec3
    quaternion_xyzw: tuple[float, float, float, float]
    mean_error: float = 0.0
    params: int = 0x01  # bit 0: tracking valid

    @property
    def tracking_valid(self) -> bool:
        return bool(self.params & 0x01)


@dataclass
class Marker:
    """A labelled marker (and the layout of an asset's markers)."""

    marker_id: int
    position: Vec3
    size: float = 0.014
    params: int = 0
    residual: float = 0.0


@dataclass
class Skeleton:
    skeleton_id: int
    rigid_bodies: list[RigidBody]


@dataclass
class Asset:
    """A Motive 3.1 (NatNet 4.1) asset: rigid bodies (the rigid-body layout) and markers."""

    asset_id: int
    rigid_bodies: list[RigidBody]
    markers: list[Marker]


@dataclass
class Analog:
    """A force plate or a device: per channel, that frame's analog samples."""

    analog_id: int
    channels: list[list[float]]


@dataclass
class Frame:
    frame_number: int
    rigid_bodies: list[RigidBody] = field(default_factory=list)
    marker_sets: list[tuple[str, list[Vec3]]] = field(default_factory=list)
    other_markers: list[Vec3] = field(default_factory=list)
    skeletons: list[Skeleton] = field(default_factory=list)
    assets: list[Asset] = field(default_factory=list)
    labeled_markers: list[Marker] = field(default_factory=list)
    force_plates: list[Analog] = field(default_factory=list)
    devices: list[Analog] = field(default_factory=list)
    timecode: int = 0
    timecode_sub: int = 0
    timestamp: float = 0.0  # seconds (Motive's frame time)
    stamp_camera_mid_exposure: int = 0  # high-resolution clock ticks
    stamp_data_received: int = 0
    stamp_transmit: int = 0
    precision_timestamp: tuple[int, int] | None = None  # (seconds, fractional), 4.1 on
    params: int = 0  # 0x01 recording, 0x02 tracked models changed
    # What the decoder skipped, by count (it does not keep the contents).
    skipped: dict[str, int] = field(default_factory=dict)
    # 4.1: sections whose byte count disagrees with their contents (diagnostic only; parsing uses the counts).
    size_mismatches: int = 0

    def latency_s(self, clock_frequency: float) -> float | None:
        """transmit - mid-exposure in seconds, or None where the stamps cannot give one."""
        if clock_frequency <= 0 or self.stamp_camera_mid_exposure == 0 or \
                self.stamp_transmit < self.stamp_camera_mid_exposure:
            return None
        latency = (self.stamp_transmit - self.stamp_camera_mid_exposure) / clock_frequency
        return latency if latency < 1.0 else None


@dataclass
class ServerInfo:
    """NAT_SERVERINFO (sSender_Server): name, application version, NatNet version; from 3.0 on also the high
    resolution clock frequency, the data port and the multicast settings."""

    name: str
    app_version: tuple[int, int, int, int]
    natnet_version: tuple[int, int, int, int]
    clock_frequency: int | None = None
    data_port: int | None = None
    multicast: bool | None = None
    multicast_group: str | None = None

    @property
    def version(self) -> Version:
        return self.natnet_version[0], self.natnet_version[1]


# ---- encoding ----
def message(message_id: int, payload: bytes = b"") -> bytes:
    if len(payload) > MAX_PACKET_BYTES - _HEADER.size:
        raise ValueError(f"NatNet payload of {len(payload)} bytes does not fit one packet")
    return _HEADER.pack(message_id, len(payload)) + payload


def _rigid_body(rb: RigidBody) -> bytes:
    return _RIGID_BODY.pack(rb.body_id, *rb.position, *rb.quaternion_xyzw, rb.mean_error, rb.params)


def _marker(m: Marker) -> bytes:
    return _MARKER.pack(m.marker_id, *m.position, m.size, m.params, m.residual)


def _analog(a: Analog) -> bytes:
    out = bytearray(struct.pack("<ii", a.analog_id, len(a.channels)))
    for samples in a.channels:
        out += struct.pack(f"<i{len(samples)}f", len(samples), *samples)
    return bytes(out)


def encode_frame(frame: Frame, version: Version) -> bytes:
    """NAT_FRAMEOFDATA for NatNet `version`, header included, as Motive lays it out (the precision timestamp
    from 4.1 on only)."""
    if version not in SUPPORTED_VERSIONS:
        raise ValueError(f"cannot encode NatNet {version}")
    sized = has_section_sizes(version)
    out = bytearray(_I32.pack(frame.frame_number))

    def section(count: int, data: bytes) -> None:
        out.extend(_I32.pack(count))
        if sized:
            out.extend(_I32.pack(len(data)))
        out.extend(data)

    section(len(frame.marker_sets), b"".join(
        name.encode() + b"\0" + _I32.pack(len(markers)) + b"".join(struct.pack("<3f", *m) for m in markers)
        for name, markers in frame.marker_sets))
    section(len(frame.other_markers), b"".join(struct.pack("<3f", *m) for m in frame.other_markers))
    section(len(frame.rigid_bodies), b"".join(_rigid_body(rb) for rb in frame.rigid_bodies))
    section(len(frame.skeletons), b"".join(
        struct.pack("<ii", s.skeleton_id, len(s.rigid_bodies)) + b"".join(_rigid_body(rb) for rb in s.rigid_bodies)
        for s in frame.skeletons))
    if version >= (4, 1):
        section(len(frame.assets), b"".join(
            struct.pack("<ii", a.asset_id, len(a.rigid_bodies)) + b"".join(_rigid_body(rb) for rb in a.rigid_bodies)
            + _I32.pack(len(a.markers)) + b"".join(_marker(m) for m in a.markers) for a in frame.assets))
    elif frame.assets:
        raise ValueError(f"NatNet {version} has no asset data")
    section(len(frame.labeled_markers), b"".join(_marker(m) for m in frame.labeled_markers))
    section(len(frame.force_plates), b"".join(_analog(a) for a in frame.force_plates))
    section(len(frame.devices), b"".join(_analog(a) for a in frame.devices))
    out += _SUFFIX.pack(frame.timecode, frame.timecode_sub, frame.timestamp, frame.stamp_camera_mid_exposure,
                        frame.stamp_data_received, frame.stamp_transmit)
    if has_precision_timestamp(version):
        out += _PRECISION.pack(*(frame.precision_timestamp or (0, 0)))
    out += struct.pack("<h", frame.params) + _I32.pack(0)  # params, end-of-data tag
    return message(NAT_FRAMEOFDATA, bytes(out))


def restamp(packet: bytes, version: Version, mid_exposure: int, data_received: int, transmit: int) -> bytes:
    """An encode_frame packet (of the same version) with its three high-resolution stamps rewritten: a server
    stamps the transmit time last, just before the packet goes."""
    at = len(packet) - EOD_BYTES - _PARAMS.size - (PRECISION_BYTES if has_precision_timestamp(version) else 0) - 24
    out = bytearray(packet)
    struct.pack_into("<QQQ", out, at, mid_exposure, data_received, transmit)
    return bytes(out)


def encode_server_info(info: ServerInfo) -> bytes:
    """NAT_SERVERINFO: the 3.0+ sSender_Server layout when a clock frequency is given, else the bare sSender."""
    name = info.name.encode()[:255]
    payload = name + b"\0" * (256 - len(name)) + bytes(info.app_version) + bytes(info.natnet_version)
    if info.clock_frequency is not None:
        group = socket.inet_aton(info.multicast_group or MULTICAST_GROUP)
        payload += struct.pack("<QH?", info.clock_frequency, info.data_port or DATA_PORT, bool(info.multicast)) + group
    return message(NAT_SERVERINFO, payload)


def encode_connect(version: Version | None = None) -> bytes:
    """NAT_CONNECT as the SDK's Python sample lays it out (270 bytes + NUL: 'Ping', the requested NatNet version
    at bytes 265..268), which is what Motive is used to receiving."""
    payload = bytearray(271)
    payload[:4] = b"Ping"
    if version is not None:
        payload[265:269] = bytes((version[0], version[1], 0, 0))
    return message(NAT_CONNECT, bytes(payload))


def encode_empty_modeldef() -> bytes:
    """NAT_MODELDEF with no data descriptions."""
    return message(NAT_MODELDEF, _I32.pack(0))


@dataclass
class MarkerSetDescription:
    """A marker set's data description (type 0): its name and its markers' names."""

    name: str
    marker_names: list[str]


@dataclass
class RigidBodyDescription:
    """A rigid body's data description (type 1): name, id, parent id (-1: none), the offset from its parent and,
    per marker, its position in the body's frame, its required active label (0: passive) and its name."""

    name: str
    body_id: int
    markers: list[tuple[Vec3, int, str]] = field(default_factory=list)
    parent_id: int = -1
    offset: Vec3 = (0.0, 0.0, 0.0)


def _cstring(text: str) -> bytes:
    data = text.encode()
    if b"\0" in data:
        raise ValueError(f"a NatNet name cannot hold a NUL: {text!r}")
    return data + b"\0"


def encode_modeldef(descriptions: typing.Sequence[MarkerSetDescription | RigidBodyDescription],
                    version: Version) -> bytes:
    """NAT_MODELDEF for NatNet `version`, as the SDK's PacketClient reads it: the dataset count, then per dataset
    its type, (4.1 on) its own byte count, and the description; a rigid body lists its markers (3.0 on) and
    their names (4.0 on: "(major >= 4)" in UnpackRigidBodyDescription)."""
    if version not in SUPPORTED_VERSIONS:
        raise ValueError(f"cannot encode NatNet {version}")
    out = bytearray(_I32.pack(len(descriptions)))
    for d in descriptions:
        if isinstance(d, MarkerSetDescription):
            kind = 0
            data = _cstring(d.name) + _I32.pack(len(d.marker_names)) + b"".join(map(_cstring, d.marker_names))
        else:
            kind = 1
            data = _cstring(d.name) + struct.pack("<ii3f", d.body_id, d.parent_id, *d.offset)
            data += _I32.pack(len(d.markers)) + b"".join(struct.pack("<3f", *m[0]) for m in d.markers)
            data += b"".join(_I32.pack(m[1]) for m in d.markers)
            if version >= (4, 0):
                data += b"".join(_cstring(m[2]) for m in d.markers)
        out += _I32.pack(kind) + (_I32.pack(len(data)) if has_section_sizes(version) else b"") + data
    return message(NAT_MODELDEF, bytes(out))


def encode_response(text: str) -> bytes:
    """NAT_RESPONSE carrying a string, e.g. "Bitstream,4.1.0.0", the answer to "Bitstream". No NUL after it: the
    SDK's Python client, which asks "Bitstream" on start (print_configuration), takes int() of every part up to
    the end of the datagram, so the answer it works with carries none (the C++ sample reads either)."""
    return message(NAT_RESPONSE, _cstring(text)[:-1])


# ---- decoding ----
class _Reader:
    __slots__ = ("data", "end", "pos")

    def __init__(self, data: bytes, start: int, end: int) -> None:
        self.data, self.pos, self.end = data, start, end

    @property
    def remaining(self) -> int:
        return self.end - self.pos

    def take(self, n: int) -> int:
        """Advance n bytes, returning where they start; past the end is a truncated packet."""
        if n < 0 or self.pos + n > self.end:
            raise NatNetError("truncated", f"needs {n} bytes at offset {self.pos}, {self.remaining} left")
        at = self.pos
        self.pos += n
        return at

    def unpack(self, st: struct.Struct) -> tuple[typing.Any, ...]:
        return st.unpack_from(self.data, self.take(st.size))

    def i32(self) -> int:
        return _I32.unpack_from(self.data, self.take(4))[0]

    def count(self, min_item_bytes: int, what: str) -> int:
        n = self.i32()
        if n < 0 or n * min_item_bytes > self.remaining:
            raise NatNetError("malformed", f"{what} count {n} does not fit the {self.remaining} bytes left")
        return n

    def string(self) -> None:
        nul = self.data.find(b"\0", self.pos, self.end)
        if nul < 0:
            raise NatNetError("truncated", f"unterminated string at offset {self.pos}")
        self.pos = nul + 1


def _read_rigid_body(r: _Reader) -> RigidBody:
    rid, x, y, z, qx, qy, qz, qw, err, params = r.unpack(_RIGID_BODY)
    return RigidBody(rid, (x, y, z), (qx, qy, qz, qw), err, params)


def _skip_analog(r: _Reader, what: str) -> None:
    r.take(4)  # id
    for _ in range(r.count(4, f"{what} channel")):
        r.take(4 * r.count(4, f"{what} sample"))


def decode_header(packet: bytes) -> tuple[int, int]:
    """(message id, payload size); the size must match the datagram."""
    if len(packet) < _HEADER.size:
        raise NatNetError("truncated", f"{len(packet)}-byte packet has no header")
    message_id, size = _HEADER.unpack_from(packet, 0)
    if size + _HEADER.size > len(packet):
        raise NatNetError("truncated", f"header says {size} bytes, the packet holds {len(packet) - _HEADER.size}")
    if size + _HEADER.size < len(packet):
        raise NatNetError("malformed", f"header says {size} bytes, the packet holds {len(packet) - _HEADER.size}")
    return message_id, size


def decode_request(packet: bytes) -> tuple[int, bytes]:
    """A request to a server -> (message id, payload). Like decode_header, except that one NUL beyond the header's
    byte count is accepted: the SDK's Python client (NatNetClient.send_request) appends one to every request and
    counts it for NAT_CONNECT and NAT_REQUEST but not for NAT_REQUEST_MODELDEF, NAT_REQUEST_FRAMEOFDATA and
    NAT_KEEPALIVE (size 0, 5 bytes sent), and Motive answers them."""
    if len(packet) >= _HEADER.size:
        message_id, size = _HEADER.unpack_from(packet, 0)
        if len(packet) == _HEADER.size + size + 1 and packet[-1] == 0:
            return message_id, packet[_HEADER.size:-1]
    message_id, size = decode_header(packet)
    return message_id, packet[_HEADER.size:]


def decode_frame(packet: bytes, version: Version) -> Frame:
    """NAT_FRAMEOFDATA (header included) of NatNet `version` -> Frame; NatNetError (with its reason) otherwise.
    The whole payload must be accounted for (the params, then nothing or the 4-byte end-of-data tag), so a
    packet of another layout than `version` is refused rather than misread."""
    message_id, size = decode_header(packet)
    if message_id != NAT_FRAMEOFDATA:
        raise NatNetError("not_a_frame", f"message id {message_id} on the data stream")
    if version not in SUPPORTED_VERSIONS:
        raise NatNetError("unknown_version", f"NatNet {version[0]}.{version[1]} is not supported")
    sized = has_section_sizes(version)
    r = _Reader(packet, _HEADER.size, _HEADER.size + size)
    frame = Frame(r.i32())

    def begin(min_item_bytes: int, what: str) -> tuple[int, int, int]:
        n = r.count(min_item_bytes, what)
        declared = r.i32() if sized else -1
        return n, declared, r.pos

    def end(declared: int, start: int) -> None:
        if sized and declared != r.pos - start:
            frame.size_mismatches += 1

    n, declared, start = begin(5, "marker set")  # name (>= 1 byte) + count
    for _ in range(n):
        r.string()
        r.take(12 * r.count(12, "marker"))
    end(declared, start)
    frame.skipped["marker_sets"] = n
    n, declared, start = begin(12, "unlabelled marker")
    r.take(12 * n)
    end(declared, start)
    frame.skipped["other_markers"] = n
    n, declared, start = begin(RIGID_BODY_BYTES, "rigid body")
    frame.rigid_bodies = [_read_rigid_body(r) for _ in range(n)]
    end(declared, start)
    n, declared, start = begin(8, "skeleton")
    for _ in range(n):
        r.take(4)
        r.take(RIGID_BODY_BYTES * r.count(RIGID_BODY_BYTES, "skeleton rigid body"))
    end(declared, start)
    frame.skipped["skeletons"] = n
    if version >= (4, 1):
        n, declared, start = begin(12, "asset")
        for _ in range(n):
            r.take(4)
            r.take(RIGID_BODY_BYTES * r.count(RIGID_BODY_BYTES, "asset rigid body"))
            r.take(MARKER_BYTES * r.count(MARKER_BYTES, "asset marker"))
        end(declared, start)
        frame.skipped["assets"] = n
    n, declared, start = begin(MARKER_BYTES, "labelled marker")
    r.take(MARKER_BYTES * n)
    end(declared, start)
    frame.skipped["labeled_markers"] = n
    for what in ("force_plates", "devices"):
        n, declared, start = begin(8, what)
        for _ in range(n):
            _skip_analog(r, what)
        end(declared, start)
        frame.skipped[what] = n
    (frame.timecode, frame.timecode_sub, frame.timestamp, frame.stamp_camera_mid_exposure,
     frame.stamp_data_received, frame.stamp_transmit) = r.unpack(_SUFFIX)
    if has_precision_timestamp(version):
        frame.precision_timestamp = typing.cast(tuple[int, int], r.unpack(_PRECISION))
    frame.params = r.unpack(_PARAMS)[0]
    if r.remaining not in (0, EOD_BYTES):
        raise NatNetError("malformed", f"{r.remaining} bytes left after the frame suffix: not a NatNet "
                                       f"{version[0]}.{version[1]} frame")
    return frame


def decode_server_info(packet: bytes) -> ServerInfo:
    message_id, size = decode_header(packet)
    if message_id != NAT_SERVERINFO:
        raise NatNetError("not_server_info", f"message id {message_id}")
    if size < 264:
        raise NatNetError("truncated", f"server info of {size} bytes")
    p = packet[_HEADER.size:]
    info = ServerInfo(p[:256].split(b"\0", 1)[0].decode(errors="replace"), tuple(p[256:260]), tuple(p[260:264]))
    if size >= 264 + 15:
        info.clock_frequency, info.data_port, info.multicast = struct.unpack_from("<QH?", p, 264)
        info.multicast_group = socket.inet_ntoa(p[275:279])
    return info


class FrameDecoder:
    """decode_frame with the drops counted by reason instead of raised."""

    def __init__(self, version: Version | None = None) -> None:
        self.version = version
        self.frames = 0
        self.dropped: collections.Counter[str] = collections.Counter()
        self.last_error = ""

    @property
    def dropped_total(self) -> int:
        return sum(self.dropped.values())

    def decode(self, packet: bytes) -> Frame | None:
        if self.version is None:
            self.dropped["no_version"] += 1
            self.last_error = "frame before the server said its NatNet version"
            return None
        try:
            frame = decode_frame(packet, self.version)
        except NatNetError as exc:
            self.dropped[exc.reason] += 1
            self.last_error = str(exc)
            return None
        self.frames += 1
        return frame


# ---- coordinates ----
def yup_to_enu_position(p: typing.Sequence[float]) -> Vec3:
    """Motive Y-up (x, y up, z) -> ENU z-up: (x, -z, y), +90 degrees about x."""
    return float(p[0]), -float(p[2]), float(p[1])


def enu_to_yup_position(p: typing.Sequence[float]) -> Vec3:
    return float(p[0]), float(p[2]), -float(p[1])


def yup_to_enu_quaternion(q_xyzw: typing.Sequence[float]) -> tuple[float, float, float, float]:
    """Motive (qx, qy, qz, qw), Y-up -> (w, x, y, z) ENU: the rotation's axis maps like a position."""
    x, y, z, w = (float(v) for v in q_xyzw)
    return w, x, -z, y


def enu_to_yup_quaternion(q_wxyz: typing.Sequence[float]) -> tuple[float, float, float, float]:
    """(w, x, y, z) ENU -> Motive (qx, qy, qz, qw), Y-up."""
    w, x, y, z = (float(v) for v in q_wxyz)
    return x, z, -y, w


def to_world(rb: RigidBody, up_axis: str) -> tuple[Vec3, tuple[float, float, float, float], bool]:
    """A rigid body's ENU position, (w, x, y, z) unit quaternion with w >= 0, and whether it is usable (tracking
    valid and finite; an unusable one gets the identity and the origin)."""
    if up_axis == "y":
        position, q = yup_to_enu_position(rb.position), yup_to_enu_quaternion(rb.quaternion_xyzw)
    else:
        qx, qy, qz, qw = rb.quaternion_xyzw
        position, q = tuple(map(float, rb.position)), (float(qw), float(qx), float(qy), float(qz))
    norm = math.sqrt(sum(v * v for v in q))
    if not (rb.tracking_valid and all(map(math.isfinite, position)) and math.isfinite(norm) and norm > 0.5):
        return (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), False
    sign = 1.0 if q[0] >= 0 else -1.0
    return typing.cast(Vec3, position), typing.cast(tuple[float, float, float, float],
                                                    tuple(sign * v / norm for v in q)), True
