"""The NatNet mocap source (groundstation/natnet.py), its Motive stand-in (natnet_sim.py) and the replay source
(mocap_replay.py).

Unit parts: the frame encoder/decoder round trip for every supported NatNet version with every section present;
the packets checked with an independent parser, OptiTrack's own Python NatNet client (PyPI `natnetsdk`, the
SDK's NatNetClient.py; the check is skipped where it is not installed), natnet_sim's answers to that client's own
request datagrams included; NatNet 4.0 as Motive sends it (no precision timestamp, per the SDK's PacketClient.cpp);
malformed, truncated and random packets counted and never raised; the Y-up -> ENU mapping against rotation
matrices. Live parts: natnet_sim --synthetic and natnet.py inside a private network namespace (multicast on lo),
NC_MOCAP checked at the subscriber, then mocap_replay republishing a log recorded from it; natnetsdk's
NatNetClient connected to natnet_sim in every version it offers."""

from __future__ import annotations

import json
import math
import os
import random
import select
import shutil
import socket
import struct
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from netcatch.groundstation import natnet_codec as nc

REPO = Path(__file__).resolve().parents[1]
NAMESPACE = shutil.which("unshare") is not None and os.geteuid() == 0


def rb(body_id: int, position, q_xyzw, params: int = 1, err: float = 0.0005) -> nc.RigidBody:
    return nc.RigidBody(body_id, tuple(map(float, position)), tuple(map(float, q_xyzw)), err, params)


def full_frame(version: nc.Version) -> nc.Frame:
    """A frame with every section populated, so that every skip is exercised."""
    h = math.sqrt(0.5)
    frame = nc.Frame(
        123456,
        rigid_bodies=[rb(1, (0.5, 1.25, -2.0), (0, h, 0, h)), rb(2, (-1.0, 0.3, 4.0), (0.5, 0.5, 0.5, 0.5)),
                      rb(7, (0, 0, 0), (0, 0, 0, 1), params=0)],
        marker_sets=[("pursuer", [(0.1, 0.2, 0.3), (0.4, 0.5, 0.6)]), ("all", [(1, 2, 3)] * 5), ("", [])],
        other_markers=[(9.0, 8.0, 7.0)] * 3,
        skeletons=[nc.Skeleton(11, [rb(100 + i, (i, i, i), (0, 0, 0, 1)) for i in range(4)]), nc.Skeleton(12, [])],
        labeled_markers=[nc.Marker((1 << 16) | i, (i * 0.1, 1.0, 2.0), 0.014, 0x08, 0.0003) for i in range(6)],
        force_plates=[nc.Analog(1, [[1.0, 2.0, 3.0], [4.0], []]), nc.Analog(2, [])],
        devices=[nc.Analog(5, [[0.5] * 8, [0.25] * 8])],
        timecode=0x01020304, timecode_sub=77, timestamp=12.345678901, stamp_camera_mid_exposure=10_000_000_123,
        stamp_data_received=10_000_020_000, stamp_transmit=10_000_040_123, params=0x02)
    if version >= (4, 1):
        frame.assets = [nc.Asset(31, [rb(300, (1, 2, 3), (0, 0, 0, 1))], [nc.Marker(301, (1, 1, 1))]),
                        nc.Asset(32, [], [])]
        frame.precision_timestamp = (1_700_000_000, 123_456)
    return frame


# ---- (a) round trip ----
@pytest.mark.parametrize("version", nc.SUPPORTED_VERSIONS)
def test_frame_round_trip(version):
    frame = full_frame(version)
    packet = nc.encode_frame(frame, version)
    got = nc.decode_frame(packet, version)
    assert got.frame_number == frame.frame_number
    assert len(got.rigid_bodies) == 3
    for a, b in zip(got.rigid_bodies, frame.rigid_bodies, strict=True):
        assert a.body_id == b.body_id and a.params == b.params and a.tracking_valid == b.tracking_valid
        np.testing.assert_allclose(a.position, b.position, rtol=0, atol=1e-6)
        np.testing.assert_allclose(a.quaternion_xyzw, b.quaternion_xyzw, rtol=0, atol=1e-7)
        assert a.mean_error == pytest.approx(b.mean_error, rel=1e-6)
    expected = {"marker_sets": 3, "other_markers": 3, "skeletons": 2, "labeled_markers": 6, "force_plates": 2,
                "devices": 1} | ({"assets": 2} if version >= (4, 1) else {})
    assert got.skipped == expected
    assert (got.timecode, got.timecode_sub, got.timestamp, got.params) == \
        (frame.timecode, frame.timecode_sub, frame.timestamp, frame.params)
    assert (got.stamp_camera_mid_exposure, got.stamp_data_received, got.stamp_transmit) == \
        (frame.stamp_camera_mid_exposure, frame.stamp_data_received, frame.stamp_transmit)
    assert got.precision_timestamp == (frame.precision_timestamp if version >= (4, 1) else None)
    assert got.size_mismatches == 0
    assert got.latency_s(10e6) == pytest.approx(4e-3, abs=1e-9)
    again = nc.decode_frame(nc.restamp(packet, version, 5, 6, 7), version)
    assert (again.stamp_camera_mid_exposure, again.stamp_data_received, again.stamp_transmit) == (5, 6, 7)
    assert again.rigid_bodies == got.rigid_bodies and again.params == got.params
    # every layout is different: a frame of one version is refused as another, not misread
    for other in nc.SUPPORTED_VERSIONS:
        if nc.has_section_sizes(other) != nc.has_section_sizes(version):
            with pytest.raises(nc.NatNetError):
                nc.decode_frame(packet, other)


def with_precision_timestamp(packet: bytes, precision: tuple[int, int]) -> bytes:
    """A 3.x/4.0 frame with a precision timestamp put in before its params (what PyPI natnetsdk 4.1.1 reads from
    NatNet 4.0 on, and Motive sends from 4.1 on only)."""
    payload = packet[4:]
    at = len(payload) - nc.EOD_BYTES - 2
    return nc.message(nc.NAT_FRAMEOFDATA, payload[:at] + struct.pack("<II", *precision) + payload[at:])


def test_natnet_40_frames_have_no_precision_timestamp():
    """Motive's NatNet 4.0 frame is the 3.1 layout: the SDK 4.0 PacketClient.cpp reads no precision timestamp
    (and its NatNetTypes.h sFrameOfMocapData has none); the SDK 4.1 one reads it only where
    ((major == 4) && (minor > 0)) || (major > 4). A 4.0 frame carrying one is not Motive's: counted malformed."""
    frame = full_frame((4, 0))
    frame.precision_timestamp = (5, 6)
    packet = nc.encode_frame(frame, (4, 0))
    assert packet == nc.encode_frame(frame, (3, 1))  # byte for byte
    assert nc.decode_frame(packet, (4, 0)).precision_timestamp is None
    decoder = nc.FrameDecoder((4, 0))
    for bad in (with_precision_timestamp(packet, (5, 6)),
                nc.message(nc.NAT_FRAMEOFDATA, with_precision_timestamp(packet, (5, 6))[4:-4])):  # no EOD tag
        with pytest.raises(nc.NatNetError) as info:
            nc.decode_frame(bad, (4, 0))
        assert info.value.reason == "malformed"
        assert decoder.decode(bad) is None
    assert decoder.dropped == {"malformed": 2} and decoder.frames == 0
    # 4.1 has it, in the same place
    frame41 = full_frame((4, 1))
    assert nc.decode_frame(nc.encode_frame(frame41, (4, 1)), (4, 1)).precision_timestamp == (1_700_000_000, 123_456)


def test_requests_with_the_python_sdks_trailing_nul():
    """natnetsdk's send_request appends a NUL to every request; for NAT_REQUEST_MODELDEF, NAT_REQUEST_FRAMEOFDATA
    and NAT_KEEPALIVE the header's byte count (0) leaves it out. decode_request takes it; anything else that does
    not match its header is still refused."""
    for message_id in (nc.NAT_REQUEST_MODELDEF, nc.NAT_REQUEST_FRAMEOFDATA, nc.NAT_KEEPALIVE):
        assert nc.decode_request(struct.pack("<HH", message_id, 0) + b"\0") == (message_id, b"")
        assert nc.decode_request(struct.pack("<HH", message_id, 0)) == (message_id, b"")  # the C++ sample's 4 bytes
    assert nc.decode_request(nc.message(nc.NAT_REQUEST, b"Bitstream\0")) == (nc.NAT_REQUEST, b"Bitstream\0")
    assert nc.decode_request(nc.message(nc.NAT_REQUEST, b"Bitstream") + b"\0") == (nc.NAT_REQUEST, b"Bitstream")
    header = struct.pack("<HH", nc.NAT_REQUEST_MODELDEF, 0)
    for bad, reason in ((header + b"\0\0", "malformed"), (header + b"x", "malformed"),
                        (struct.pack("<HH", 4, 3) + b"\0", "truncated"), (b"\x04\x00\x00", "truncated")):
        with pytest.raises(nc.NatNetError) as info:
            nc.decode_request(bad)
        assert info.value.reason == reason
        with pytest.raises(nc.NatNetError):  # frames and server info stay exact
            nc.decode_header(bad)
    with pytest.raises(nc.NatNetError):
        nc.decode_header(struct.pack("<HH", 4, 0) + b"\0")


def test_server_info_and_requests_round_trip():
    info = nc.ServerInfo("Motive", (3, 1, 0, 0), (4, 1, 0, 0), 10_000_000, 1511, True, "239.255.42.99")
    assert nc.decode_server_info(nc.encode_server_info(info)) == info
    bare = nc.ServerInfo("Old", (2, 0, 0, 0), (3, 0, 0, 0))
    assert nc.decode_server_info(nc.encode_server_info(bare)) == bare
    assert nc.decode_header(nc.encode_connect((4, 1))) == (nc.NAT_CONNECT, 271)
    assert nc.encode_connect((4, 1))[4 + 265:4 + 269] == bytes((4, 1, 0, 0))
    assert nc.parse_version("4.1.0.0") == (4, 1)
    for bad in ("5.0", "2.9", "four", "4"):
        with pytest.raises(ValueError):
            nc.parse_version(bad)


# ---- (b) an independent parser: OptiTrack's Python NatNet client ----
def sdk_client():
    sdk = pytest.importorskip("natnetsdk.NatNetClient", reason="the independent parser is PyPI natnetsdk==4.1.1")
    return sdk.NatNetClient()


def sdk_layout(version: nc.Version) -> nc.Version:
    """The version to hand natnetsdk 4.1.1's parser for a frame of `version`. Its suffix reads the precision
    timestamp from NatNet 4.0 on (`if major >= 4`, under a comment saying "4.1 and later"); Motive sends it from
    4.1 on (the SDK's PacketClient.cpp), and the SDK 4.0 PacketClient.cpp has no 4.0-only condition in the frame
    data: a 4.0 frame is the 3.1 layout and is checked as such."""
    return (3, 1) if version == (4, 0) else version


def sdk_unpack(packet: bytes, version: nc.Version):
    message_id, size = struct.unpack_from("<HH", packet)
    assert message_id == 7
    offset, data = sdk_client()._NatNetClient__unpack_mocap_data(packet[4:], size, *version)
    return offset, size, data


def assert_sdk_frame(data, frame: nc.Frame, precision: bool) -> None:
    """natnetsdk's decoding of a frame against the frame it was packed from."""
    assert data.prefix_data.frame_number == frame.frame_number
    bodies = data.rigid_body_data.rigid_body_list
    assert [b.id_num for b in bodies] == [b.body_id for b in frame.rigid_bodies]
    for got, want in zip(bodies, frame.rigid_bodies, strict=True):
        np.testing.assert_allclose(got.pos, want.position, atol=1e-6)
        np.testing.assert_allclose(got.rot, want.quaternion_xyzw, atol=1e-7)
        assert got.tracking_valid == want.tracking_valid
        assert got.error == pytest.approx(want.mean_error, rel=1e-6)
    assert [len(m.marker_pos_list) for m in data.marker_set_data.marker_data_list] == \
        [len(markers) for _, markers in frame.marker_sets]
    assert [bytes(m.model_name).decode() for m in data.marker_set_data.marker_data_list] == \
        [name for name, _ in frame.marker_sets]
    assert len(data.labeled_marker_data.labeled_marker_list) == len(frame.labeled_markers)
    s = data.suffix_data
    assert (s.timecode, s.timecode_sub, s.timestamp, s.param) == \
        (frame.timecode, frame.timecode_sub, frame.timestamp, frame.params)
    assert (s.stamp_camera_mid_exposure, s.stamp_data_received, s.stamp_transmit) == \
        (frame.stamp_camera_mid_exposure, frame.stamp_data_received, frame.stamp_transmit)
    if precision:
        assert (s.prec_timestamp_secs, s.prec_timestamp_frac_secs) == (frame.precision_timestamp or (0, 0))


@pytest.mark.parametrize("version", nc.SUPPORTED_VERSIONS)
def test_packets_parse_with_the_sdk(version):
    """natnetsdk 4.1.1 is NatNetClient.py of OptiTrack's SDK; every section present, all of it consumed."""
    frame = full_frame(version)
    packet = nc.encode_frame(frame, version)
    offset, size, data = sdk_unpack(packet, sdk_layout(version))
    assert offset == size - 4  # all but the end-of-data tag, which the SDK's Python sample does not read
    assert_sdk_frame(data, frame, nc.has_precision_timestamp(version))
    assert [len(m.marker_pos_list) for m in data.marker_set_data.marker_data_list] == [2, 5, 0]
    assert len(data.legacy_other_markers.marker_pos_list) == 3
    assert [len(s.rigid_body_list) for s in data.skeleton_data.skeleton_list] == [4, 0]
    assert [len(f.channel_data_list) for f in data.force_plate_data.force_plate_list] == [3, 0]
    assert [len(d.channel_data_list) for d in data.device_data.device_list] == [2]
    if version >= (4, 1):
        assert [len(a.rigid_body_list) for a in data.asset_data.asset_list] == [1, 0]


def test_sdk_411_reads_a_precision_timestamp_natnet_40_does_not_have():
    """The one disagreement with natnetsdk 4.1.1, pinned: told NatNet 4.0, it reads 8 bytes past Motive's 4.0
    frame (so its client fails on every frame of a Motive 3.0 server); it reads a 4.0 frame only where one
    carries the precision timestamp, which natnet.py counts malformed (test_natnet_40_frames_have_no_...)."""
    frame = full_frame((4, 0))
    packet = nc.encode_frame(frame, (4, 0))
    with pytest.raises(struct.error):
        sdk_unpack(packet, (4, 0))
    padded = with_precision_timestamp(packet, (5, 6))
    offset, size, data = sdk_unpack(padded, (4, 0))
    assert offset == size - 4 and (data.suffix_data.prec_timestamp_secs, data.suffix_data.prec_timestamp_frac_secs) \
        == (5, 6)
    assert nc.FrameDecoder((4, 0)).decode(padded) is None


def test_server_info_parses_with_the_sdk():
    client = sdk_client()
    packet = nc.encode_server_info(nc.ServerInfo("Motive", (3, 1, 2, 0), (4, 1, 0, 0), 10_000_000, 1511, True))
    client._NatNetClient__unpack_server_info(packet[4:], len(packet) - 4, 0, 0)
    assert client.get_application_name() == "Motive"
    assert list(client.get_server_version()) == [3, 1, 2, 0]
    assert list(client.get_nat_net_version_server()) == [4, 1, 0, 0]


@pytest.mark.parametrize("version", nc.SUPPORTED_VERSIONS)
def test_simulator_frames_parse_with_the_sdk(version):
    """natnet_sim's own frames (marker sets and labelled markers alongside the bodies), Y-up on the wire, in every
    version it offers."""
    from netcatch.groundstation import natnet_sim

    sim = natnet_sim.NatNetSim.__new__(natnet_sim.NatNetSim)  # the frame building only, no sockets
    sim.up_axis, sim.start_utime, sim.frame_number, sim.clock_frequency = "y", 0, 9, 1e7
    position, q = natnet_sim.circle_pose(9, 200.0, (0.0, 0.0, 1.5), 1.0, 4.0)
    frame = sim.frame([sim.body(1, position, q), sim.body(2, (1.0, 2.0, 0.5), (1.0, 0.0, 0.0, 0.0))], 2_000_000)
    frame.stamp_transmit = frame.stamp_camera_mid_exposure + 30_000
    offset, size, data = sdk_unpack(nc.encode_frame(frame, version), sdk_layout(version))
    assert offset == size - 4
    assert_sdk_frame(data, frame, nc.has_precision_timestamp(version))
    assert data.suffix_data.stamp_camera_mid_exposure == 20_000_000  # 2 s at 10 MHz
    body = data.rigid_body_data.rigid_body_list[0]
    np.testing.assert_allclose(body.pos, (position[0], 1.5, -position[1]), atol=1e-6)  # Motive: y up, z = -north
    assert len(data.labeled_marker_data.labeled_marker_list) == 8
    assert [bytes(m.model_name).decode() for m in data.marker_set_data.marker_data_list] == ["body_1", "body_2", "all"]
    # each body's markers where its model definition's markers are, turned and moved by its pose
    for body, marker_set in zip(data.rigid_body_data.rigid_body_list, data.marker_set_data.marker_data_list,
                                strict=False):  # (the last marker set is 'all')
        qx, qy, qz, qw = body.rot
        want = np.asarray(body.pos) + np.asarray(natnet_sim.MARKER_OFFSETS_M) @ matrix((qw, qx, qy, qz)).T
        np.testing.assert_allclose(marker_set.marker_pos_list, want, atol=1e-6)


def sdk_request(command: int, text: str = "") -> bytes:
    """The datagram natnetsdk's NatNetClient.send_request puts on the wire for a request."""
    client = sdk_client()

    class Capture:
        data = b""

        def sendto(self, data, address) -> int:
            self.data = bytes(data)
            return len(data)

    capture = Capture()
    client.send_request(capture, command, text, ("127.0.0.1", nc.COMMAND_PORT))
    return capture.data


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.parametrize("version", nc.SUPPORTED_VERSIONS)
def test_simulator_answers_the_sdk_requests(version):
    """natnetsdk's own requests, as it sends them (the trailing NUL included), to natnet_sim's command port on
    127.0.0.1: each answered as Motive answers it and the answers read by natnetsdk; none counted malformed."""
    from netcatch.groundstation import natnet_sim

    sdk = sdk_client()
    port = free_udp_port()
    args = natnet_sim.build_parser().parse_args(["--lcm-url", "memq://", "--synthetic", "--natnet-version",
                                                 f"{version[0]}.{version[1]}", "--command-port", str(port)])
    sim = natnet_sim.NatNetSim(args)
    peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    peer.bind(("127.0.0.1", 0))

    def ask(packet: bytes, answered: bool = True) -> bytes | None:
        peer.sendto(packet, ("127.0.0.1", port))
        time.sleep(0.01)
        sim.poll(0.0)
        ready, _, _ = select.select([peer], [], [], 1.0 if answered else 0.1)
        return peer.recv(nc.MAX_PACKET_BYTES + 1) if ready else None

    try:
        requests = {name: sdk_request(getattr(sdk, name)) for name in
                    ("NAT_CONNECT", "NAT_REQUEST_MODELDEF", "NAT_REQUEST_FRAMEOFDATA", "NAT_KEEPALIVE")}
        assert [len(requests[n]) for n in requests] == [4 + 271, 5, 5, 5]  # header count 271, 0, 0, 0 (+ the NUL)
        info = ask(requests["NAT_CONNECT"])
        sdk._NatNetClient__process_message(info)
        assert sdk.get_application_name().startswith("Motive")
        assert list(sdk.get_nat_net_version_server()) == [*version, 0, 0]
        assert (sdk.get_major(), sdk.get_minor()) == version

        modeldef = ask(requests["NAT_REQUEST_MODELDEF"])
        message_id, size = struct.unpack_from("<HH", modeldef)
        assert message_id == nc.NAT_MODELDEF
        offset, descs = sdk._NatNetClient__unpack_data_descriptions(modeldef[4:], size, *version)
        assert offset == size  # every byte of it described
        assert [bytes(m.marker_set_name).decode() for m in descs.marker_set_list] == ["body_1", "body_2", "all"]
        assert [len(m.marker_names_list) for m in descs.marker_set_list] == [4, 4, 8]
        assert [bytes(n).decode() for n in descs.marker_set_list[0].marker_names_list] == \
            ["Marker1", "Marker2", "Marker3", "Marker4"]
        assert [(bytes(r.sz_name).decode(), r.id_num, r.parent_id) for r in descs.rigid_body_list] == \
            [("body_1", 1, -1), ("body_2", 2, -1)]
        for r in descs.rigid_body_list:
            assert [m.active_label for m in r.rb_marker_list] == [0, 0, 0, 0]
            np.testing.assert_allclose([m.pos for m in r.rb_marker_list], natnet_sim.MARKER_OFFSETS_M, atol=1e-7)
            assert [m.marker_name for m in r.rb_marker_list] == \
                (["Marker1", "Marker2", "Marker3", "Marker4"] if version >= (4, 0) else [""] * 4)

        empty = ask(requests["NAT_REQUEST_FRAMEOFDATA"])  # before the first frame: an empty one
        offset, size, data = sdk_unpack(empty, sdk_layout(version))
        assert offset == size - 4 and data.rigid_body_data.rigid_body_list == []
        sim.tick(0.0)  # one synthetic frame (multicast with TTL 0; where no route lets it out, counted)
        latest = ask(requests["NAT_REQUEST_FRAMEOFDATA"])
        assert latest == sim.last_packet
        offset, size, data = sdk_unpack(latest, sdk_layout(version))
        assert offset == size - 4 and data.prefix_data.frame_number == 1
        assert [b.id_num for b in data.rigid_body_data.rigid_body_list] == [1, 2]

        assert ask(requests["NAT_KEEPALIVE"], answered=False) is None  # Motive does not answer a keep-alive
        bitstream = ask(sdk_request(sdk.NAT_REQUEST, "Bitstream"))  # what the SDK sample's print_configuration asks
        assert struct.unpack_from("<HH", bitstream)[0] == nc.NAT_RESPONSE
        sdk._NatNetClient__process_message(bitstream)
        assert list(sdk.get_nat_net_version_server()) == [*version, 0, 0]
        unknown = ask(sdk_request(sdk.NAT_REQUEST, "SetPlaybackLooping,0"))
        assert unknown == nc.message(nc.NAT_UNRECOGNIZED_REQUEST)
        assert ask(nc.message(nc.NAT_DISCONNECT), answered=False) is None
        assert ask(struct.pack("<HH", nc.NAT_REQUEST_MODELDEF, 9) + b"\0", answered=False) is None  # malformed
        assert dict(sim.commands) == {"connect": 1, "modeldef": 1, "frame": 2, "keepalive": 1, "request": 1,
                                      "unrecognized": 1, "disconnect": 1, "malformed": 1}
    finally:
        peer.close()
        sim.command_socket.close()
        sim.data_socket.close()
@pytest.mark.parametrize("version", [(3, 0), (4, 0), (4, 1)])
def test_every_truncation_is_refused(version):
    packet = nc.encode_frame(full_frame(version), version)
    payload = packet[4:]
    for cut in range(len(payload) + 1):
        bad = nc.message(nc.NAT_FRAMEOFDATA, payload[:cut])
        if cut in (len(payload), len(payload) - 4):  # with and without the end-of-data tag
            assert nc.decode_frame(bad, version).frame_number == 123456
            continue
        with pytest.raises(nc.NatNetError) as info:
            nc.decode_frame(bad, version)
        assert info.value.reason in ("truncated", "malformed")
        with pytest.raises(nc.NatNetError):  # the datagram cut short of its header's size
            nc.decode_frame(packet[:cut + 3], version)


def test_random_and_corrupted_packets_are_counted_never_raised():
    rng = random.Random(7)
    good = nc.encode_frame(full_frame((4, 1)), (4, 1))
    decoder = nc.FrameDecoder((4, 1))
    packets = []
    for _ in range(3000):  # random payloads behind a plausible header
        body = bytes(rng.getrandbits(8) for _ in range(rng.randint(0, 300)))
        packets.append(nc.message(nc.NAT_FRAMEOFDATA, body))
    for _ in range(3000):  # a valid packet with bytes overwritten (counts, lengths, strings)
        b = bytearray(good)
        for _ in range(rng.randint(1, 6)):
            b[rng.randrange(4, len(b))] = rng.getrandbits(8)
        packets.append(bytes(b))
    packets += [bytes(rng.getrandbits(8) for _ in range(rng.randint(0, 64))) for _ in range(1000)]  # raw noise
    packets += [b"", b"\x07", b"\x07\x00\xff\xff", nc.encode_empty_modeldef(), nc.encode_connect()]
    big = bytearray(good)
    struct.pack_into("<i", big, 8, 2**31 - 1)  # a marker-set count that cannot fit
    packets.append(bytes(big))
    for packet in packets:
        decoder.decode(packet)  # must not raise
    assert decoder.frames + decoder.dropped_total == len(packets)
    random_only = nc.FrameDecoder((4, 1))
    for packet in packets[:3000] + packets[6000:]:
        assert random_only.decode(packet) is None
    print(f"fuzz: {decoder.dropped_total} of {len(packets)} dropped: {dict(decoder.dropped)}")
    assert set(decoder.dropped) <= {"truncated", "malformed", "not_a_frame"}
    assert nc.FrameDecoder(None).decode(good) is None
    unknown = nc.FrameDecoder((5, 0))
    assert unknown.decode(good) is None and unknown.dropped == {"unknown_version": 1}
    for _ in range(500):  # server info: only NatNetError
        try:
            nc.decode_server_info(bytes(rng.getrandbits(8) for _ in range(rng.randint(0, 300))))
        except nc.NatNetError:
            pass


# ---- (d) Y-up -> ENU ----
def matrix(q_wxyz) -> np.ndarray:
    w, x, y, z = q_wxyz
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


# Motive Y-up (x, y up, z) -> ENU: +90 degrees about x (so Motive's up is ENU's up and its +z is south).
R_YUP_TO_ENU = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


def test_yup_to_enu_position_and_quaternion():
    assert np.linalg.det(R_YUP_TO_ENU) == pytest.approx(1.0)
    np.testing.assert_allclose(R_YUP_TO_ENU @ [0, 1, 0], [0, 0, 1])
    assert nc.yup_to_enu_position((1.0, 2.0, 3.0)) == (1.0, -3.0, 2.0)
    rng = np.random.default_rng(3)
    for _ in range(200):
        p = rng.normal(size=3)
        np.testing.assert_allclose(nc.yup_to_enu_position(p), R_YUP_TO_ENU @ p, atol=1e-12)
        np.testing.assert_allclose(nc.enu_to_yup_position(nc.yup_to_enu_position(p)), p, atol=1e-12)
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)  # Motive's (qx, qy, qz, qw)
        m_motive = matrix((q[3], q[0], q[1], q[2]))
        q_enu = nc.yup_to_enu_quaternion(q)
        np.testing.assert_allclose(matrix(q_enu), R_YUP_TO_ENU @ m_motive @ R_YUP_TO_ENU.T, atol=1e-12)
        np.testing.assert_allclose(nc.enu_to_yup_quaternion(q_enu), q, atol=1e-12)
    # a known rotation: +90 degrees about Motive's up (y) is +90 degrees of yaw in ENU, nose from east to north
    h = math.sqrt(0.5)
    q_enu = nc.yup_to_enu_quaternion((0.0, h, 0.0, h))
    np.testing.assert_allclose(q_enu, (h, 0.0, 0.0, h), atol=1e-12)
    np.testing.assert_allclose(matrix(q_enu) @ [1, 0, 0], [0, 1, 0], atol=1e-12)
    # +90 degrees about Motive's z (ENU south) tips the nose up
    np.testing.assert_allclose(matrix(nc.yup_to_enu_quaternion((0.0, 0.0, h, h))) @ [1, 0, 0], [0, 0, 1],
                               atol=1e-12)


def test_to_world_normalises_and_flags_unusable_bodies():
    position, q, valid = nc.to_world(rb(1, (1, 2, 3), (0, 0, 0, -2.0)), "y")
    assert valid and position == (1.0, -3.0, 2.0) and q == (1.0, 0.0, 0.0, 0.0)
    position, q, valid = nc.to_world(rb(1, (1, 2, 3), (0.1, 0.2, 0.3, 0.9)), "z")
    assert valid and position == (1.0, 2.0, 3.0)
    np.testing.assert_allclose(q, np.array([0.9, 0.1, 0.2, 0.3]) / np.linalg.norm([0.9, 0.1, 0.2, 0.3]))
    for bad in (rb(1, (1, 2, 3), (0, 0, 0, 1), params=0), rb(1, (math.nan, 0, 0), (0, 0, 0, 1)),
                rb(1, (0, 0, 0), (0, 0, 0, 0))):
        assert nc.to_world(bad, "y") == ((0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), False)


# ---- (e) live, inside a private network namespace ----
LIVE_PY = textwrap.dedent("""
    import json, math, random, signal, socket, subprocess, sys, time
    sys.path.insert(0, sys.argv[1])
    import lcm
    from netcatch.groundstation import messages, natnet as nn
    from netcatch.groundstation import natnet_codec as nc
    out, latency = sys.argv[2], float(sys.argv[3])
    url, py = messages.SESSION_URL, sys.executable
    nclcm = messages.types()
    lc = lcm.LCM(url)
    got, beats = [], {}
    lc.subscribe("NC_MOCAP", lambda ch, data: got.append((time.time_ns() // 1000, data)))
    def beat(ch, data):
        hb = nclcm.heartbeat_t.decode(data)
        beats[hb.process] = hb.detail
    lc.subscribe("NC_HEARTBEAT", beat)

    def serve(seconds, until=None):
        end = time.monotonic() + seconds
        while time.monotonic() < end and not (until and until()):
            lc.handle_timeout(20)

    def stop(p):
        p.send_signal(signal.SIGINT)
        text = p.communicate(timeout=10)[0]
        return {"code": p.returncode, "stats": json.loads(text.strip().splitlines()[-1]) if text.strip() else None}

    # the wire itself, as any NatNet client sees it
    raw = nn.multicast_receiver(nc.MULTICAST_GROUP, nc.DATA_PORT)
    mod = lambda name, *a: subprocess.Popen([py, "-m", "netcatch.groundstation." + name, "--lcm-url", url, *a],
                                            stdout=subprocess.PIPE, text=True)
    sim = mod("natnet_sim", "--synthetic", "--rate-hz", "200", "--latency-s", str(latency))
    client = mod("natnet")
    serve(15.0, lambda: len(got) >= 20)
    got.clear()
    t0 = time.monotonic()
    # garbage into the data group while the stream runs: each must be counted and dropped
    tx = nn.multicast_sender("", 0)
    rng = random.Random(5)
    valid = nc.encode_frame(nc.Frame(1, [nc.RigidBody(1, (0, 0, 0), (0, 0, 0, 1))]), (4, 1))
    garbage = [nc.message(7, bytes(rng.getrandbits(8) for _ in range(rng.randint(1, 120)))) for _ in range(10)]
    garbage += [valid[:-9], valid[:3], nc.encode_frame(nc.Frame(2), (3, 0)), nc.encode_empty_modeldef(), b"\\x07"]
    garbage += [bytes(rng.getrandbits(8) for _ in range(40)) for _ in range(5)]
    for i, g in enumerate(garbage):
        tx.sendto(g, (nc.MULTICAST_GROUP, nc.DATA_PORT))
        serve(0.05)
    serve(2.0 - (time.monotonic() - t0))
    wire = []
    while (packet := nn.receive(raw)) is not None and len(wire) < 5000:
        wire.append(packet[0].hex())
    live = list(got)
    stats = {"sim": stop(sim), "client": stop(client)}
    heartbeats = dict(beats)

    log = lcm.EventLog(out + "/recorded.lcmlog", "w", overwrite=True)
    for t, data in live:
        log.write_event(t, "NC_MOCAP", data)
    log.close()
    serve(0.3)  # what the stopped processes sent last, before listening for the replay
    got.clear()
    replay = mod("mocap_replay", out + "/recorded.lcmlog")
    serve((live[-1][0] - live[0][0]) * 1e-6 + 4.0, lambda: len(got) >= len(live))
    serve(0.3)
    stats["replay"] = stop(replay)
    replayed = list(got)

    # --from-truth: one frame per NC_VEHICLE_TRUTH, sent latency later; SIGUSR2 to the client: a 0.1 s outage
    sim = mod("natnet_sim", "--from-truth", "--latency-s", "0.003")
    client = mod("natnet", "--dropout-s", "0.1")
    truths, n = [], 0
    def publish_truth():
        global n
        t = nclcm.vehicle_truth_t()
        t.utime, t.seq = time.time_ns() // 1000, n
        yaw = 0.01 * n
        t.position_m = [1.0 + 0.001 * n, -2.0, 0.75]
        t.quaternion_wxyz = [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]
        lc.publish("NC_VEHICLE_TRUTH", t.encode())
        truths.append((t.utime, t.position_m, t.quaternion_wxyz))
        n += 1
    got.clear()
    next_t = time.monotonic()
    while len(truths) < 3000 and len(got) < 350:
        publish_truth()
        if len(got) >= 20 and not any(k == "usr2" for k in beats):
            client.send_signal(signal.SIGUSR2)
            beats["usr2"] = len(truths)
        next_t += 0.005
        serve(max(0.0, next_t - time.monotonic()))
    serve(0.2)
    stats["truth_sim"], stats["truth_client"] = stop(sim), stop(client)
    json.dump({"live": [[t, d.hex()] for t, d in live], "replayed": [[t, d.hex()] for t, d in replayed],
               "truth": [[t, list(p), list(q)] for t, p, q in truths],
               "from_truth": [[t, d.hex()] for t, d in got],
               "stats": stats, "heartbeats": heartbeats, "garbage": len(garbage), "wire": wire[-50:]},
              open(out + "/live.json", "w"))
""")


@pytest.fixture(scope="module")
def live(tmp_path_factory):
    if not NAMESPACE:
        pytest.skip("needs root and unshare for the private network namespace")
    from netcatch.groundstation import messages

    messages.types()  # the bindings, built here rather than inside the namespace
    out = tmp_path_factory.mktemp("natnet")
    script = out / "live.py"
    script.write_text(LIVE_PY)
    result = subprocess.run(["unshare", "-n", "sh", "-c", "ip link set lo up && ip route add 224.0.0.0/4 dev lo && "
                             f"{sys.executable} {script} {REPO} {out} 0.004"], cwd=REPO, capture_output=True,
                            text=True, timeout=120)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    data = json.loads((out / "live.json").read_text())
    nclcm = messages.types()
    for key in ("live", "replayed", "from_truth"):
        data[key] = [(t, nclcm.mocap_frame_t.decode(bytes.fromhex(d))) for t, d in data[key]]
    return data


def test_live_frames_at_200_hz_on_the_circle(live):
    """LCM drops rather than queues: on a loaded machine the subscriber may miss a few frames; the frame numbers
    give the stream's own pace, and what was missed is bounded."""
    frames = live["live"]
    assert len(frames) > 300, len(frames)
    rx = np.array([t for t, _ in frames], np.float64) * 1e-6
    numbers = np.array([m.frame_number for _, m in frames])
    rate = (numbers[-1] - numbers[0]) / (rx[-1] - rx[0])
    received = len(frames) / (numbers[-1] - numbers[0] + 1)
    print(f"live: {len(frames)} frames, {rate:.1f} frame numbers/s, {100 * received:.1f} % received, "
          f"frame-number steps {np.unique(np.diff(numbers))}")
    assert 180.0 < rate < 210.0
    assert np.all(np.diff(numbers) > 0)
    assert received > 0.9
    for _, m in frames:
        assert m.num_bodies == 2 and list(m.body_id) == [1, 2] and all(m.tracking_valid)
        x, y, z = m.position_m[0]
        angle = 2 * math.pi * m.frame_number / (200.0 * 4.0)  # natnet_sim.circle_pose, after Y-up and back
        assert (x, y, z) == pytest.approx((math.cos(angle), math.sin(angle), 1.5), abs=2e-6)
        yaw = angle + math.pi / 2
        assert list(m.quaternion_wxyz[0]) == pytest.approx([abs(math.cos(yaw / 2)), 0.0, 0.0,
                                                            math.copysign(1, math.cos(yaw / 2)) * math.sin(yaw / 2)],
                                                           abs=2e-6)
        assert tuple(m.position_m[1]) == pytest.approx((1.0, 2.0, 0.5), abs=1e-6)
        assert m.latency_s == pytest.approx(0.004, abs=1e-6)
    # utime is the capture time: the subscriber sees each frame a little more than the latency after it
    delay = rx - np.array([m.utime for _, m in frames]) * 1e-6
    print(f"live: receive - utime median {1e3 * np.median(delay):.3f} ms, max {1e3 * delay.max():.3f} ms")
    assert 0.004 <= np.min(delay) and np.median(delay) < 0.004 + 0.005


def test_live_wire_is_yup_natnet_41(live):
    assert live["wire"], "nothing seen on the data group"
    frames = [nc.decode_frame(bytes.fromhex(p), (4, 1)) for p in live["wire"] if p and p[:4] == "0700" and
              len(bytes.fromhex(p)) > 200]
    assert frames
    for f in frames:
        assert f.rigid_bodies[0].position[1] == pytest.approx(1.5, abs=1e-6)  # height on Motive's y
        assert f.skipped["marker_sets"] == 3 and f.skipped["labeled_markers"] == 8


def test_live_client_counts_garbage_and_reports(live):
    stats = live["stats"]
    for name in ("sim", "client"):
        assert stats[name]["code"] == 0, stats
    client = stats["client"]["stats"]
    assert client["process"] == "mocap"
    assert client["server"]["name"].startswith("Motive") and client["natnet_version"] == "4.1"
    assert client["server"]["clock_frequency"] == 10_000_000
    dropped = {k: v for k, v in client["packets_dropped"].items() if k != "no_version"}
    assert live["garbage"] - 2 <= sum(dropped.values()) <= live["garbage"], client  # every one, bar UDP loss
    assert client["frames_published"] >= len(live["live"])
    assert client["latency_unknown"] == 0 and client["section_size_mismatches"] == 0
    assert client["latency_ms"]["median"] == pytest.approx(4.0, abs=1e-3)
    detail = live["heartbeats"]["mocap"]
    print("heartbeat:", detail, "| sim:", live["heartbeats"].get("natnet_sim"))
    assert "NatNet 4.1" in detail and "frames/s" in detail and "dropped" in detail


def test_replay_republishes_the_recorded_frames_at_their_pace(live):
    recorded, replayed = live["live"], live["replayed"]
    assert live["stats"]["replay"]["code"] == 0
    assert live["stats"]["replay"]["stats"]["frames_published"] == len(recorded)
    # the same frame numbers in the same order (the subscriber may miss a few on a loaded machine)
    by_number = {m.frame_number: (t, m) for t, m in recorded}
    numbers = [m.frame_number for _, m in replayed]
    assert numbers == sorted(numbers) and set(numbers) <= set(by_number) and len(numbers) > 0.9 * len(recorded)
    pairs = [(by_number[m.frame_number], (t, m)) for t, m in replayed]
    for (_, a), (_, b) in pairs:
        assert list(a.body_id) == list(b.body_id) and a.latency_s == b.latency_s
        assert np.array_equal(a.position_m, b.position_m) and np.array_equal(a.quaternion_wxyz, b.quaternion_wxyz)
    # re-stamped to now with the recorded spacing, and paced like the recording
    shift = {b.utime - a.utime for (_, a), (_, b) in pairs}
    assert len(shift) == 1 and shift.pop() > 0
    rec_t = np.array([ta for (ta, _), _ in pairs], np.float64) * 1e-6
    rep_t = np.array([tb for _, (tb, _) in pairs], np.float64) * 1e-6
    assert rep_t[-1] - rep_t[0] == pytest.approx(rec_t[-1] - rec_t[0], rel=0.1)
    lag = (rep_t - rep_t[0]) - (rec_t - rec_t[0])
    lag -= np.median(lag)  # the first frame's own delay
    print(f"replay: {len(replayed)} of {len(recorded)} frames seen, pace error median "
          f"{1e3 * np.median(np.abs(lag)):.3f} ms, p95 {1e3 * np.percentile(np.abs(lag), 95):.3f} ms")
    assert np.median(np.abs(lag)) < 0.002 and np.percentile(np.abs(lag), 90) < 0.02


def test_from_truth_frames_are_the_vehicle_truth_at_capture_time(live):
    truth, frames = live["truth"], live["from_truth"]
    assert len(frames) > 300, len(frames)
    index = [round((m.position_m[0][0] - 1.0) / 0.001) for _, m in frames]  # the truth's x says which it was
    # one frame per truth received: frame number - truth index only falls where the simulator missed a truth
    offset = np.array([m.frame_number - i for (_, m), i in zip(frames, index, strict=True)])
    assert np.all(np.diff(offset) <= 0) and offset[0] - offset[-1] < 0.3 * len(frames)
    for (_, m), i in zip(frames, index, strict=True):
        utime, position, q = truth[i]
        assert m.num_bodies == 1 and m.body_id[0] == 1 and m.tracking_valid[0]
        np.testing.assert_allclose(m.position_m[0], position, atol=1e-6)
        np.testing.assert_allclose(m.quaternion_wxyz[0], np.copysign(1.0, q[0]) * np.asarray(q), atol=1e-6)
        assert m.latency_s >= 0.003
        # the capture time is the truth's: off by the loopback transit and the stamp-to-send time only, even where
        # the simulator was late (latency_s then says so)
        assert abs(m.utime - utime) < 5000, (m.utime - utime)
    numbers = np.array([m.frame_number for _, m in frames])
    steps = np.diff(numbers)
    assert np.all(steps > 0)
    # the SIGUSR2 outage: one hole of about 0.1 s (20 frames) in an otherwise (nearly) complete sequence
    client = live["stats"]["truth_client"]["stats"]
    assert 5 <= client["frames_in_outages"] <= 25 and client["frame_gaps"] <= 5
    assert abs(steps.max() - 1 - client["frames_in_outages"]) <= 2 and np.sum(steps > 1) <= 3, \
        np.unique(steps, return_counts=True)
    offsets = np.array([m.utime - truth[i][0] for (_, m), i in zip(frames, index, strict=True)])
    lat = np.array([m.latency_s for _, m in frames])
    # (the simulator's lateness is a benchmark figure: only a defect crosses these; what it reports is its own)
    assert np.median(lat) < 0.003 + 0.005 and np.percentile(lat, 95) < 0.003 + 0.030, np.percentile(lat, 95)
    assert np.median(np.abs(offsets)) < 300
    print(f"from truth: latency median {1e3 * np.median(lat):.3f} ms (3 ms modelled), utime - truth utime "
          f"median {np.median(offsets):.0f} us, max {offsets.max():.0f} us")


def write_mocap_log(path: Path, n: int, nclcm, period_us: int = 5000) -> list:
    import lcm

    log = lcm.EventLog(str(path), "w", overwrite=True)
    frames = []
    for i in range(n):
        m = nclcm.mocap_frame_t()
        m.utime, m.seq, m.frame_number, m.latency_s = 1_000_000 + i * period_us, i, 500 + i, 0.003
        m.num_bodies, m.body_id, m.position_m = 1, [1], [[0.1 * i, 0.0, 1.0]]
        m.quaternion_wxyz, m.tracking_valid = [[1.0, 0.0, 0.0, 0.0]], [True]
        log.write_event(m.utime + 3000, "NC_MOCAP", m.encode())
        log.write_event(m.utime + 3100, "NC_OTHER", b"ignored")
        frames.append(m)
    log.write_event(2_000_000_000, "NC_MOCAP", b"\x00" * 12)  # malformed: counted, skipped
    log.close()
    return frames


def test_replay_reads_damaged_logs_and_loops(tmp_path):
    import signal as signal_mod

    from netcatch.groundstation import messages, mocap_replay

    nclcm = messages.types()
    path = tmp_path / "m.lcmlog"
    frames = write_mocap_log(path, 20, nclcm)
    got, malformed, ending = mocap_replay.read_frames(str(path), "NC_MOCAP", nclcm)
    assert [m.frame_number for _, m in got] == [m.frame_number for m in frames] and malformed == 1
    assert ending == "end of log"
    cut = tmp_path / "cut.lcmlog"
    cut.write_bytes(path.read_bytes()[: path.stat().st_size // 2 + 7])
    part, _, _ = mocap_replay.read_frames(str(cut), "NC_MOCAP", nclcm)
    assert 5 < len(part) < 20 and [m.frame_number for _, m in part] == [m.frame_number for m in frames][: len(part)]

    previous = signal_mod.getsignal(signal_mod.SIGUSR2)
    try:
        proc = mocap_replay.MocapReplay(mocap_replay.argparse.Namespace(
            lcm_url="memq://", params=None, log=str(path), channel="NC_MOCAP", loop=True, start_delay_s=0.0,
            dropout_at=None, dropout_s=0.2))
    finally:
        signal_mod.signal(signal_mod.SIGUSR2, previous)
    out = []
    proc.lc.subscribe("NC_MOCAP", lambda ch, data: out.append(nclcm.mocap_frame_t.decode(data)))
    deadline = time.monotonic() + 5.0
    while len(out) < 45 and time.monotonic() < deadline:
        proc.poll(time.monotonic())
        proc.lc.handle_timeout(1)
    assert [m.frame_number for m in out[:45]] == ([m.frame_number for m in frames] * 3)[:45]
    utimes = np.array([m.utime for m in out[:45]])
    assert set(np.diff(utimes)) == {5000}  # the loop goes on one recorded period after the last frame
    assert [m.seq for m in out[:45]] == list(range(45)) and proc.loops == 2


# ---- (f) live: OptiTrack's own Python client (natnetsdk) against natnet_sim, inside a private namespace ----
SDK_LIVE_PY = textwrap.dedent("""
    import json, os, signal, subprocess, sys, threading, time, traceback
    sys.path.insert(0, sys.argv[1])
    from natnetsdk.NatNetClient import NatNetClient
    from netcatch.groundstation import messages, natnet as nn
    from netcatch.groundstation import natnet_codec as nc
    out, versions = sys.argv[2], sys.argv[3].split(",")
    report = open(out + "/sdk_live.json", "w")
    sys.stdout = open(os.devnull, "w")  # the SDK's client prints every frame it decodes

    def summary(mocap, offset, size, version):
        s = mocap.suffix_data
        return {"offset": offset, "size": size, "version": version, "frame_number": mocap.prefix_data.frame_number,
                "bodies": [[b.id_num, list(b.pos), list(b.rot), b.tracking_valid, b.error]
                           for b in mocap.rigid_body_data.rigid_body_list],
                "marker_sets": [[bytes(m.model_name).decode(), len(m.marker_pos_list)]
                                for m in mocap.marker_set_data.marker_data_list],
                "labeled_markers": len(mocap.labeled_marker_data.labeled_marker_list),
                "suffix": [s.timecode, s.timecode_sub, s.timestamp, s.stamp_camera_mid_exposure,
                           s.stamp_data_received, s.stamp_transmit, s.param]}

    results = {}
    waker = nn.multicast_sender("", 0)
    for version in versions:
        raw = nn.multicast_receiver(nc.MULTICAST_GROUP, nc.DATA_PORT)
        sim = subprocess.Popen([sys.executable, "-m", "netcatch.groundstation.natnet_sim", "--lcm-url",
                                messages.SESSION_URL, "--synthetic", "--rate-hz", "200", "--natnet-version", version],
                               stdout=subprocess.PIPE, text=True)
        client = NatNetClient()
        client.set_client_address("0.0.0.0")  # any interface: the group's datagrams reach a socket bound to it
        client.set_server_address("127.0.0.1")
        client.set_print_level(0)
        got = {"messages": {"data": [], "command": []}, "frames": {"data": [], "command": []}, "failures": [],
               "modeldef": [], "responses": []}
        process_message = client._NatNetClient__process_message
        unpack_mocap = client._NatNetClient__unpack_mocap_data
        unpack_descriptions = client._NatNetClient__unpack_data_descriptions

        def channel():
            return "data" if threading.current_thread() is client.data_thread else "command"

        def on_mocap(data, size, major, minor):
            offset, mocap = unpack_mocap(data, size, major, minor)
            got["frames"][channel()].append(summary(mocap, offset, size, [major, minor]))
            return offset, mocap

        def on_descriptions(data, size, major, minor):
            offset, descs = unpack_descriptions(data, size, major, minor)
            got["modeldef"].append({
                "offset": offset, "size": size,
                "marker_sets": [[bytes(m.marker_set_name).decode(), [bytes(n).decode() for n in m.marker_names_list]]
                                for m in descs.marker_set_list],
                "rigid_bodies": [[bytes(r.sz_name).decode(), r.id_num, r.parent_id, list(r.pos),
                                  [[m.marker_name, m.active_label, list(m.pos)] for m in r.rb_marker_list]]
                                 for r in descs.rigid_body_list]})
            return offset, descs

        def on_message(data, print_level=0):  # the SDK's own handler, failures recorded instead of ending its thread
            ch = channel()
            message_id = int.from_bytes(data[:2], "little")
            # the version it parses with: 0.0 until the server info has come (frames before it are misread); read
            # once, before the parse: the command thread may set it while a frame is parsed
            version = [client.get_major(), client.get_minor()]
            got["messages"][ch].append([message_id, *version])
            if message_id == nc.NAT_RESPONSE:
                got["responses"].append(bytes(data[4:]).hex())
            try:
                return process_message(data, print_level)
            except Exception:
                got["failures"].append([ch, message_id, traceback.format_exc(limit=1)[-300:], version])
                return message_id

        client._NatNetClient__process_message = on_message
        client._NatNetClient__unpack_mocap_data = on_mocap
        client._NatNetClient__unpack_data_descriptions = on_descriptions
        deadline = time.monotonic() + 10.0  # natnet_sim is up (its command port too) once its frames come
        while nn.receive(raw) is None and time.monotonic() < deadline:
            time.sleep(0.01)
        assert client.run()
        deadline = time.monotonic() + 5.0
        while not client.connected() and time.monotonic() < deadline:
            time.sleep(0.02)
        got["connected"] = client.connected()
        got["server"] = [client.get_application_name(), list(client.get_server_version()),
                         list(client.get_nat_net_version_server())]
        time.sleep(1.5)
        # what the SDK's sample asks on connect and on its keys: model definitions, a frame, a keep-alive, and
        # (print_configuration -> refresh_configuration) the "Bitstream" command
        server = (client.server_ip_address, client.command_port)
        for request in (client.NAT_REQUEST_MODELDEF, client.NAT_REQUEST_FRAMEOFDATA, client.NAT_KEEPALIVE):
            client.send_request(client.command_socket, request, "", server)
        client.refresh_configuration()
        time.sleep(0.5)
        got["bitstream"] = list(client.get_nat_net_version_server())
        # its command thread waits up to 2 s for a datagram before it sees the stop: wake it
        client.stop_threads = True
        waker.sendto(nc.message(nc.NAT_MESSAGESTRING, b"bye\\0"), client.command_socket.getsockname())
        client.shutdown()  # before the simulator stops: the SDK's data thread only ends on a datagram
        sim.send_signal(signal.SIGINT)
        text = sim.communicate(timeout=10)[0]
        got["sim"] = json.loads(text.strip().splitlines()[-1])
        got["sim_code"] = sim.returncode
        wire = []
        while (packet := nn.receive(raw)) is not None:
            wire.append(packet[0].hex())
        raw.close()
        got["wire"] = wire
        results[version] = got
    json.dump(results, report)
""")

SDK_VERSIONS = ("3.0", "3.1", "4.0", "4.1")


@pytest.fixture(scope="module")
def sdk_live(tmp_path_factory):
    if not NAMESPACE:
        pytest.skip("needs root and unshare for the private network namespace")
    pytest.importorskip("natnetsdk.NatNetClient", reason="OptiTrack's client is PyPI natnetsdk==4.1.1")
    from netcatch.groundstation import messages

    messages.types()
    out = tmp_path_factory.mktemp("natnetsdk")
    script = out / "sdk_live.py"
    script.write_text(SDK_LIVE_PY)
    result = subprocess.run(["unshare", "-n", "sh", "-c", "ip link set lo up && ip route add 224.0.0.0/4 dev lo && "
                             f"{sys.executable} {script} {REPO} {out} {','.join(SDK_VERSIONS)}"], cwd=REPO,
                            capture_output=True, text=True, timeout=180)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    return json.loads((out / "sdk_live.json").read_text())


def wire_frames(got: dict, version: nc.Version) -> dict[int, nc.Frame]:
    """natnet.py's decoding of the frames seen on the data group, by frame number."""
    frames = {}
    for p in got["wire"]:
        packet = bytes.fromhex(p)
        if packet[:2] == b"\x07\x00":
            frame = nc.decode_frame(packet, version)
            frames[frame.frame_number] = frame
    return frames


def assert_same_frame(sdk: dict, frame: nc.Frame) -> None:
    assert sdk["frame_number"] == frame.frame_number
    assert [b[0] for b in sdk["bodies"]] == [b.body_id for b in frame.rigid_bodies]
    for (_, pos, rot, valid, err), want in zip(sdk["bodies"], frame.rigid_bodies, strict=True):
        assert tuple(pos) == want.position and tuple(rot) == want.quaternion_xyzw  # the same float32s
        assert valid == want.tracking_valid and err == want.mean_error
    assert len(sdk["marker_sets"]) == frame.skipped["marker_sets"]
    assert sdk["labeled_markers"] == frame.skipped["labeled_markers"]
    assert sdk["suffix"] == [frame.timecode, frame.timecode_sub, frame.timestamp, frame.stamp_camera_mid_exposure,
                             frame.stamp_data_received, frame.stamp_transmit, frame.params]


@pytest.mark.parametrize("text", SDK_VERSIONS)
def test_sdk_client_connects_and_its_requests_are_answered(sdk_live, text):
    """natnetsdk's NatNetClient.run() against natnet_sim --synthetic over loopback multicast: connected, and its
    model-definition, frame, keep-alive and "Bitstream" requests answered; none counted malformed."""
    version = nc.parse_version(text)
    got = sdk_live[text]
    assert got["connected"], got["server"]
    name, _, natnet_version = got["server"]
    assert name.startswith("Motive") and natnet_version == [*version, 0, 0]
    assert got["sim_code"] == 0
    commands = got["sim"]["commands"]
    answers = [m[0] for m in got["messages"]["command"] if m[0] != nc.NAT_MESSAGESTRING]  # (the test's waker)
    print(f"natnet_sim {text}: commands {commands}, answers to the SDK's client {answers}")
    assert commands.get("malformed", 0) == 0 and commands.get("unrecognized", 0) == 0
    assert commands["connect"] >= 1 and commands["modeldef"] == 1 and commands["frame"] == 1
    assert commands["keepalive"] == 1 and commands["request"] == 1
    assert {nc.NAT_SERVERINFO, nc.NAT_MODELDEF, nc.NAT_FRAMEOFDATA, nc.NAT_RESPONSE} <= set(answers)
    assert nc.NAT_UNRECOGNIZED_REQUEST not in answers
    (modeldef,) = got["modeldef"]
    assert modeldef["offset"] == modeldef["size"]
    assert [m[0] for m in modeldef["marker_sets"]] == ["body_1", "body_2", "all"]
    assert [(r[0], r[1]) for r in modeldef["rigid_bodies"]] == [("body_1", 1), ("body_2", 2)]
    assert [bytes.fromhex(r) for r in got["responses"]] == [f"Bitstream,{text}.0.0".encode()]
    assert got["bitstream"] == [*version, 0, 0]
    # the SDK's own failures on the command channel: only the 4.0 frame it asked for (see below)
    failed = [f for f in got["failures"] if f[0] == "command"]
    assert all(f[3] == list(version) for f in failed)
    assert failed == [] if version != (4, 0) else [f[1] for f in failed] == [nc.NAT_FRAMEOFDATA]


@pytest.mark.parametrize("text", SDK_VERSIONS)
def test_sdk_client_decodes_the_stream(sdk_live, text):
    """Every frame natnetsdk's client takes from the group, with natnet_sim in each version it offers: decoded to
    its end with the values natnet.py reads from the same datagrams. NatNet 4.0 is the exception, and the
    decision: natnet_sim sends Motive's 4.0 layout (no precision timestamp, the SDK's PacketClient.cpp), which
    natnetsdk 4.1.1 (precision timestamp from 4.0 on) fails on, every frame; its parser given the layout of the
    SDK 4.0 PacketClient (= 3.1) reads every one of them with natnet.py's values."""
    version = nc.parse_version(text)
    got = sdk_live[text]
    wire = wire_frames(got, version)
    # from the server info on (before it, the SDK's client parses with version 0.0: not the stream's doing)
    data_messages = [m for m in got["messages"]["data"] if m == [nc.NAT_FRAMEOFDATA, *version]]
    assert len(data_messages) > 200 and len(wire) > 200, (len(data_messages), len(wire))
    failures = [f for f in got["failures"] if f[0] == "data" and f[3] == list(version)]
    print(f"natnetsdk {text}: {len(data_messages)} frames on the group, {len(failures)} failed"
          + (f" ({failures[0][2].strip().splitlines()[-1]})" if failures else ""))
    if version == (4, 0):
        assert len(failures) == len(data_messages) and all("struct.error" in f[2] for f in failures)
        for p in got["wire"]:
            packet = bytes.fromhex(p)
            if packet[:2] == b"\x07\x00":
                offset, size, data = sdk_unpack(packet, sdk_layout(version))
                assert offset == size - 4
                frame = nc.decode_frame(packet, version)
                assert_same_frame({"frame_number": data.prefix_data.frame_number,
                                   "bodies": [[b.id_num, b.pos, b.rot, b.tracking_valid, b.error]
                                              for b in data.rigid_body_data.rigid_body_list],
                                   "marker_sets": data.marker_set_data.marker_data_list,
                                   "labeled_markers": len(data.labeled_marker_data.labeled_marker_list),
                                   "suffix": [data.suffix_data.timecode, data.suffix_data.timecode_sub,
                                              data.suffix_data.timestamp,
                                              data.suffix_data.stamp_camera_mid_exposure,
                                              data.suffix_data.stamp_data_received,
                                              data.suffix_data.stamp_transmit, data.suffix_data.param]}, frame)
        return
    assert failures == []
    frames = [f for f in got["frames"]["data"] if f["version"] == list(version)]
    assert len(frames) == len(data_messages)
    assert all(f["offset"] == f["size"] - 4 for f in frames)  # every byte but the end-of-data tag
    common = [f for f in frames if f["frame_number"] in wire]
    assert len(common) > 0.9 * len(frames)
    for f in common:
        assert_same_frame(f, wire[f["frame_number"]])
    (asked,) = got["frames"]["command"]  # the NAT_REQUEST_FRAMEOFDATA answer, a frame of the stream
    assert asked["offset"] == asked["size"] - 4 and asked["bodies"][0][0] == 1
