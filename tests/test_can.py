"""The CAN frame set (groundstation/can/netcatch.dbc): Python (cantools) and the firmware's C codec agree,
and bad frames (checksum, stale counter, unknown id, wrong length) are counted and dropped on both sides."""

from __future__ import annotations

import struct
import subprocess

import numpy as np
import pytest

from netcatch.groundstation.can import frames

from .conftest import REPO

TOOL = REPO / "build" / "firmware" / "float" / "host" / "nc_can_tool"


@pytest.fixture(scope="module")
def db():
    subprocess.run(["make", "-s", "firmware"], cwd=REPO, check=True, capture_output=True, timeout=900)
    return frames.database()


def test_dbc_keeps_the_layout_the_c_codec_assumes(db):
    for name in frames.STATE_FRAMES:
        msg = db.get_message_by_name(name)
        signals = [s for s in msg.signals if s.name not in ("COUNTER", "CHECKSUM")]
        assert [(s.start, s.length, s.is_signed) for s in signals] == [(0, 16, True), (16, 16, True), (32, 16, True)]
    for msg in db.messages:
        assert msg.length == 8 and msg.get_signal_by_name("CHECKSUM").start == 56
        if msg.senders == ["GS"]:
            counter = msg.get_signal_by_name("COUNTER")
            assert (counter.start, counter.length) == (48, 8)
    # Bus budget: every frame at 100 Hz, ~135 bits each with stuffing, under 30 % of 1 Mbit/s.
    assert len(db.messages) * 100 * 135 < 0.3e6


def state_frames(db, state: dict[str, np.ndarray], counter: int) -> list[tuple[int, bytes]]:
    q = state["q"] if state["q"][0] >= 0 else -state["q"]
    values = {
        "GS_OWN_POSITION": dict(zip(("PX", "PY", "PZ"), state["p"], strict=True)),
        "GS_OWN_VELOCITY": dict(zip(("VX", "VY", "VZ"), state["v"], strict=True)),
        "GS_OWN_ATTITUDE": dict(zip(("QX", "QY", "QZ"), q[1:], strict=True)),
        "GS_OPPONENT_POSITION": dict(zip(("PX", "PY", "PZ"), state["op"], strict=True)),
        "GS_OPPONENT_VELOCITY": dict(zip(("VX", "VY", "VZ"), state["ov"], strict=True)),
    }
    return [(db.get_message_by_name(n).frame_id, frames.encode(db, n, {k: float(x) for k, x in v.items()}, counter))
            for n, v in values.items()]


def write_frames(path, frame_list) -> None:
    with open(path, "wb") as fh:
        for frame_id, data in frame_list:
            fh.write(struct.pack("<IB", frame_id, len(data)) + data.ljust(8, b"\0")[:8])


def run_tool(path) -> tuple[dict[str, int], np.ndarray]:
    out = subprocess.run([TOOL, "receive", path], capture_output=True, text=True, check=True).stdout.splitlines()
    counts = dict(zip(out[0].split()[0::2], (int(x) for x in out[0].split()[1::2]), strict=True))
    return counts, np.array([float(x) for x in out[1].split()[1:]], np.float32)


def test_c_decodes_what_cantools_encodes(db, tmp_path):
    rng = np.random.default_rng(0)
    q = rng.normal(size=4)
    state = {"p": rng.uniform(-4, 4, 3), "v": rng.uniform(-8, 8, 3), "q": q / np.linalg.norm(q),
             "op": rng.uniform(-4, 4, 3), "ov": rng.uniform(-8, 8, 3)}
    frame_list = state_frames(db, state, 1) + state_frames(db, state, 2)
    write_frames(tmp_path / "f.bin", frame_list)
    counts, got = run_tool(tmp_path / "f.bin")
    assert counts["states"] == 2 and counts["received"] == 10 and counts["bad_checksum"] == 0
    stats = frames.LinkStats()
    decoded = {}
    for frame_id, data in frame_list[5:]:
        decoded[db.get_message_by_frame_id(frame_id).name] = frames.decode(db, frame_id, data, stats)
    expected_p = np.float32([decoded["GS_OWN_POSITION"][k] for k in ("PX", "PY", "PZ")])
    expected_v = np.float32([decoded["GS_OWN_VELOCITY"][k] for k in ("VX", "VY", "VZ")])
    np.testing.assert_array_equal(got[0:3], expected_p)
    np.testing.assert_array_equal(got[3:6], expected_v)
    q_sent = state["q"] if state["q"][0] >= 0 else -state["q"]
    np.testing.assert_allclose(got[6:10], q_sent, atol=2e-4)
    np.testing.assert_allclose(got[10:13], state["op"], atol=6e-4)


def test_bad_frames_are_counted_and_dropped_in_c_and_python(db, tmp_path):
    rng = np.random.default_rng(1)
    state = {"p": rng.uniform(-4, 4, 3), "v": rng.uniform(-8, 8, 3), "q": np.array([1.0, 0, 0, 0]),
             "op": rng.uniform(-4, 4, 3), "ov": rng.uniform(-8, 8, 3)}
    good = state_frames(db, state, 5)
    corrupt = bytes([good[0][1][0] ^ 0x40]) + good[0][1][1:]
    bad = [(good[0][0], corrupt), good[1], good[1], (0x300, good[2][1]), (good[3][0], good[3][1][:7])]
    write_frames(tmp_path / "bad.bin", bad)
    # The truncated frame travels with dlc 7 (write_frames pads its bytes but keeps the length).
    counts, _ = run_tool(tmp_path / "bad.bin")
    assert (counts["bad_checksum"], counts["stale_counter"], counts["unknown_id"], counts["bad_length"]) == (1, 1, 1, 1)
    assert counts["states"] == 0 and counts["received"] == 1
    stats = frames.LinkStats()
    for frame_id, data in bad:
        frames.decode(db, frame_id, data, stats)
    assert (stats.bad_checksum, stats.stale_counter, stats.unknown_id, stats.bad_length) == (1, 1, 1, 1)


def test_c_command_frame_equals_cantools(db):
    msg = db.get_message_by_name("FC_COMMAND")
    for thrust, rates, motors, counter in ((9.8, (0.5, -0.25, 1.0), 1, 3), (0.0, (0.0, 0.0, 0.0), 0, 15),
                                           (70.0, (-6.0, 6.0, -4.0), 1, 0)):
        out = subprocess.run([TOOL, "command", str(thrust), *map(str, rates), str(motors), str(counter)],
                             capture_output=True, text=True, check=True).stdout.strip()
        c_bytes = bytes.fromhex(out)
        values = {"THRUST": thrust, "WX": rates[0], "WY": rates[1], "WZ": rates[2], "MOTORS_ENABLED": motors}
        assert c_bytes == frames.encode(db, "FC_COMMAND", values, counter)
        decoded = msg.decode(c_bytes)
        assert decoded["THRUST"] == pytest.approx(thrust, abs=0.01) and decoded["MOTORS_ENABLED"] == motors


def test_c_status_frame_equals_cantools(db):
    for mode, faults, selftest, heartbeat, dropped, input_counter, counter in (
            (1, 0, 1, 1234, 0, 77, 5), (2, 0x21, 1, 65535, 300, 200, 255), (4, 0x10, 0, 0, 7, 0, 0)):
        out = subprocess.run([TOOL, "status", *map(str, (mode, faults, selftest, heartbeat, dropped, input_counter,
                                                         counter))], capture_output=True, text=True, check=True)
        values = {"MODE": mode, "FAULTS": faults, "SELFTEST_OK": selftest, "HEARTBEAT": heartbeat,
                  "RX_DROPPED": min(dropped, 255), "INPUT_COUNTER": input_counter % 128}
        assert bytes.fromhex(out.stdout.strip()) == frames.encode(db, "FC_STATUS", values, counter)


def test_random_frames_never_crash_the_sanitised_codec(db, tmp_path):
    """A fuzz smoke: 20,000 random frames (ids around the GS range, any length, any bytes) through the
    ASan/UBSan build of the codec; nothing valid by chance reaches the runtime unnoticed."""
    rng = np.random.default_rng(2)
    with open(tmp_path / "fuzz.bin", "wb") as fh:
        for _ in range(20_000):
            fh.write(struct.pack("<IB", int(rng.integers(0xF0, 0x210)), int(rng.integers(0, 9)))
                     + rng.integers(0, 256, 8, dtype=np.uint8).tobytes())
    tool = REPO / "build" / "firmware" / "float" / "host-sanitize" / "nc_can_tool"
    out = subprocess.run([tool, "receive", tmp_path / "fuzz.bin"], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    counts = dict(zip(out.stdout.split()[0:12:2], (int(x) for x in out.stdout.split()[1:12:2]), strict=True))
    assert sum(counts[k] for k in ("bad_checksum", "stale_counter", "unknown_id", "bad_length", "received")) == 20_000
    assert counts["received"] < 200  # only checksum collisions (1/256 of well-formed GS frames) get through


def test_libfuzzer_smoke_on_the_link_and_runtime(db, tmp_path):
    """A short run of the `make fuzz` target (libFuzzer + ASan/UBSan over nc_can_receive and nc_fc_step,
    asserting finite in-box commands), from valid seed streams that reach the armed runtime."""
    build = subprocess.run(["make", "-s", "-C", REPO / "firmware", "MODEL_DIR=../build/export/float",
                            "OUT=../build/firmware/float", "fuzz"], capture_output=True, text=True, timeout=300)
    assert build.returncode == 0, build.stderr
    frames.fuzz_seeds(tmp_path / "corpus", count=4)
    out = subprocess.run([REPO / "build" / "firmware" / "float" / "fuzz" / "nc_link_fuzz", "-runs=20000",
                          "-max_len=1300", "-seed=1", str(tmp_path / "corpus")], capture_output=True, text=True,
                         timeout=300, cwd=tmp_path)
    assert out.returncode == 0, out.stderr[-3000:]
    assert "Done 20000 runs" in out.stderr
