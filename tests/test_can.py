"""The CAN frame set (groundstation/can/netcatch.dbc): Python (cantools) and the firmware's C codec agree,
and bad frames (checksum, duplicate or stale counter, unknown id, wrong length) are counted and dropped on both
sides, by the same freshness rule (window, wrap-around, resynchronisation); ARM and DISARM act only with the
flight computer's current arm token."""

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


def test_dbc_keeps_the_layout_the_c_codec_assumes(db, params):
    for name in frames.STATE_FRAMES:
        msg = db.get_message_by_name(name)
        signals = [s for s in msg.signals if s.name not in ("COUNTER", "CHECKSUM")]
        assert [(s.start, s.length, s.is_signed) for s in signals] == [(0, 16, True), (16, 16, True), (32, 16, True)]
    for msg in db.messages:
        assert msg.length == 8 and msg.get_signal_by_name("CHECKSUM").start == 56
        if msg.senders == ["GS"]:
            counter = msg.get_signal_by_name("COUNTER")
            assert (counter.start, counter.length) == (48, 8)
    # The token GS_CONTROL echoes has FC_STATUS's layout; the window leaves the stale-input failsafe to act first.
    token = [(db.get_message_by_name(n).get_signal_by_name("ARM_TOKEN").start,
              db.get_message_by_name(n).get_signal_by_name("ARM_TOKEN").length) for n in ("GS_CONTROL", "FC_STATUS")]
    assert token[0] == token[1] and token[0][1] >= 12
    assert params.firmware.stale_input_periods < frames.counter_window(db) <= 127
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
    """Records of nc_can_tool receive: (id, data) with dlc = len(data), or (id, data, dlc byte) for the harness's
    token aids (frames.FUZZ_*)."""
    with open(path, "wb") as fh:
        for frame_id, data, *dlc in frame_list:
            fh.write(struct.pack("<IB", frame_id, dlc[0] if dlc else len(data)) + data.ljust(8, b"\0")[:8])


def run_tool(path, tool=TOOL) -> tuple[dict[str, int], np.ndarray]:
    out = subprocess.run([tool, "receive", path], capture_output=True, text=True, check=True).stdout.splitlines()
    counts = dict(zip(out[0].split()[0::2], (int(x) for x in out[0].split()[1::2]), strict=True))
    return counts, np.array([float(x) for x in out[1].split()[1:]], np.float32)


DROP_KINDS = ("bad_checksum", "duplicate_counter", "stale_counter", "unknown_id", "bad_length")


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
    assert [counts[k] for k in DROP_KINDS] == [1, 1, 0, 1, 1]
    assert counts["states"] == 0 and counts["received"] == 1
    stats = frames.LinkStats()
    for frame_id, data in bad:
        frames.decode(db, frame_id, data, stats)
    assert [getattr(stats, k) for k in DROP_KINDS] == [1, 1, 0, 1, 1]


def test_freshness_rule_is_one_rule_in_c_and_python(db):
    """The window, counter by counter: C's nc_can_classify and frames.classify give the same verdict for every
    baseline and counter of an 8-bit (GS frames, FC_STATUS) and a 4-bit (FC_COMMAND) counter, and the cases
    the rule names hold: the wrap 255 -> 0, equal, older, far ahead."""
    w = frames.counter_window(db)
    letter = {frames.FRESH: "f", frames.DUPLICATE: "d", frames.STALE: "s"}
    for bits in (8, 4):
        out = subprocess.run([TOOL, "classify", str(bits)], capture_output=True, text=True, check=True).stdout
        table = "".join("".join(letter[frames.classify(None if last < 0 else last, c, bits, w)]
                                for c in range(1 << bits)) + "\n" for last in range(-1, 1 << bits))
        assert out == table
    verdict = lambda last, counter, bits=8: frames.classify(last, counter, bits, w)  # noqa: E731
    assert verdict(255, 0) == frames.FRESH and verdict(250, (250 + w) % 256) == frames.FRESH  # across the wrap
    assert verdict(9, 9) == frames.DUPLICATE
    assert verdict(9, 6) == frames.STALE and verdict(0, 255) == frames.STALE  # older, also across the wrap
    assert verdict(9, 9 + w) == frames.FRESH and verdict(9, 9 + w + 1) == frames.STALE  # far ahead
    assert verdict(None, 123) == frames.FRESH  # no baseline yet
    assert frames.window(4, w) == 7 and verdict(15, 6, 4) == frames.FRESH and verdict(15, 7, 4) == frames.STALE


def state_set(db, rng, counter: int) -> list[tuple[int, bytes]]:
    q = rng.normal(size=4)
    state = {"p": rng.uniform(-4, 4, 3), "v": rng.uniform(-8, 8, 3), "q": q / np.linalg.norm(q),
             "op": rng.uniform(-4, 4, 3), "ov": rng.uniform(-8, 8, 3)}
    return state_frames(db, state, counter % 256)


def control(db, request: int, counter: int, token: int = 0, aid: int = 0) -> tuple[int, bytes, int]:
    values = {"REQUEST": request, "ARM_TOKEN": token, "SESSION_STATE": 0, "EPISODE": 0, "HEARTBEAT": counter % 256}
    return db.get_message_by_name("GS_CONTROL").frame_id, frames.encode(db, "GS_CONTROL", values, counter), 8 | aid


def python_receive(db, frame_list, armed_from: int | None = None) -> frames.LinkStats:
    """frames.decode over the records, resynchronising as the flight computer does: GS_CONTROL always, the state
    frames only while the motors are off (here: before the record armed_from, the arm)."""
    stats = frames.LinkStats()
    control_id = db.get_message_by_name("GS_CONTROL").frame_id
    for k, (frame_id, data, *_) in enumerate(frame_list):
        motors_off = armed_from is None or k < armed_from
        frames.decode(db, frame_id, data, stats, resync=frame_id == control_id or motors_off)
    return stats


def decoded_position(db, frame_list) -> np.ndarray:
    values = db.decode_message(frame_list[0][0], frame_list[0][1])
    return np.float32([values["PX"], values["PY"], values["PZ"]])


def test_window_in_the_receive_path_c_and_python(db, tmp_path):
    """State sets through the C codec (nc_can_tool, the runtime disarmed) and frames.decode, with the same
    counts: the wrap 255 -> 0 is fresh, a repeated set a duplicate, an older set and a far-ahead one stale, a
    single late set never moves the baseline (the live stream goes on), and two far-ahead sets in a row
    resynchronise (motors off); the state the runtime holds is the newest fresh one."""
    rng = np.random.default_rng(5)
    w = frames.counter_window(db)
    sets = {c: state_set(db, rng, c) for c in (254, 255, 0, 1, 2)}
    older, late = state_set(db, rng, 253), state_set(db, rng, 0)
    ahead = [state_set(db, rng, 2 + w + 1 + k) for k in range(3)]
    frame_list = (sets[254] + sets[255] + sets[0] + sets[0] + older + sets[1] + late + sets[2]
                  + ahead[0] + ahead[1] + ahead[2])
    write_frames(tmp_path / "window.bin", frame_list)
    counts, state = run_tool(tmp_path / "window.bin")
    stats = python_receive(db, frame_list)
    expected = {"received": 5 * 7, "duplicate_counter": 5, "stale_counter": 5 * 3, "resyncs": 5}
    assert {k: counts[k] for k in expected} == expected
    assert {k: getattr(stats, k) for k in expected} == expected
    assert counts["states"] == 7 and counts["mode"] == 0
    np.testing.assert_array_equal(state[0:3], decoded_position(db, ahead[2]))


def test_armed_state_frames_never_resynchronise_c_and_python(db, tmp_path):
    """Armed (ACTIVE): an older state set after a newer one and two far-ahead sets in a row are all dropped and
    leave the state alone; the live stream goes on from its baseline. GS_CONTROL still resynchronises on two in
    a row. The C codec and frames.decode count alike."""
    rng = np.random.default_rng(6)
    w = frames.counter_window(db)
    live = [state_set(db, rng, 10 + k) for k in range(3)]
    older = state_set(db, rng, 9)
    ahead = [state_set(db, rng, 12 + w + 1 + k) for k in range(2)]
    frame_list = (live[0] + [control(db, 1, 40, aid=frames.FUZZ_TOKEN_CURRENT)] + live[1] + older + ahead[0]
                  + ahead[1] + [control(db, 0, 41 + w + 1), control(db, 0, 41 + w + 2)] + live[2])
    write_frames(tmp_path / "armed.bin", frame_list)
    counts, state = run_tool(tmp_path / "armed.bin")
    stats = python_receive(db, frame_list, armed_from=len(live[0]) + 1)
    expected = {"received": 5 * 3 + 2, "duplicate_counter": 0, "stale_counter": 5 * 3 + 1, "resyncs": 1}
    assert {k: counts[k] for k in expected} == expected
    assert {k: getattr(stats, k) for k in expected} == expected
    assert counts["mode"] == 1 and counts["states"] == 3
    np.testing.assert_array_equal(state[0:3], decoded_position(db, live[2]))


def test_arm_and_disarm_need_the_current_token_in_c(db, tmp_path):
    """ARM and DISARM act only with the token FC_STATUS shows (0 until the first valid frame, then drawn anew
    after every accepted request); a replayed arm, exact or with a fresh counter, cannot re-arm after a disarm;
    KILL needs no token. Tokens are learnt from the tool's output: it seeds alike on every run."""
    rng = np.random.default_rng(7)
    sequence = state_set(db, rng, 0)

    def run(extra: list) -> dict[str, int]:
        write_frames(tmp_path / "t.bin", sequence + extra)
        return run_tool(tmp_path / "t.bin")[0]

    t0 = run([])["token"]
    assert t0 != 0 and run([])["token"] == t0
    for token in (0, t0 ^ 0x5A5):  # none, or a wrong one: refused and counted, the token stays
        got = run([control(db, 1, 0, token)])
        assert (got["mode"], got["bad_token"], got["received"], got["token"]) == (0, 1, 5, t0)
    arm = control(db, 1, 0, t0)
    got = run([arm])
    t1 = got["token"]
    assert got["mode"] == 1 and got["bad_token"] == 0 and t1 not in (0, t0)
    got = run([arm, control(db, 2, 1, t0)])  # a disarm with the token the arm used
    assert (got["mode"], got["bad_token"], got["token"]) == (1, 1, t1)
    disarm = control(db, 2, 2, t1)
    got = run([arm, control(db, 2, 1, t0), disarm])
    t2 = got["token"]
    assert got["mode"] == 0 and t2 not in (0, t1)
    replays = [arm, control(db, 1, 3, t0), control(db, 1, 4, t1), *state_set(db, rng, 1)]
    got = run([arm, control(db, 2, 1, t0), disarm, *replays])
    assert (got["mode"], got["stale_counter"], got["bad_token"], got["token"]) == (0, 1, 3, t2)
    got = run([arm, disarm, control(db, 3, 3, 0)])  # kill: no token needed, and the token moves on
    assert got["mode"] == 4 and got["token"] not in (0, t2)
    got = run([arm, disarm, control(db, 3, 3, 0), control(db, 1, 4, aid=frames.FUZZ_TOKEN_CURRENT)])
    assert got["mode"] == 4 and got["bad_token"] == 0  # the arm passes the link, the latched kill refuses it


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
    for mode, faults, selftest, heartbeat, dropped, input_counter, counter, token in (
            (1, 0, 1, 1234, 0, 77, 5, 1), (2, 0x21, 1, 65535, 300, 200, 255, 4095), (4, 0x10, 0, 0, 7, 0, 0, 0xA5C)):
        out = subprocess.run([TOOL, "status", *map(str, (mode, faults, selftest, heartbeat, dropped, input_counter,
                                                         counter, token))], capture_output=True, text=True, check=True)
        values = {"MODE": mode, "ARM_TOKEN": token, "FAULTS": faults, "SELFTEST_OK": selftest,
                  "HEARTBEAT": heartbeat % 256, "RX_DROPPED": min(dropped, 255), "INPUT_COUNTER": input_counter % 128}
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
    first = out.stdout.splitlines()[0].split()
    counts = dict(zip(first[0::2], (int(x) for x in first[1::2]), strict=True))
    assert sum(counts[k] for k in (*DROP_KINDS, "bad_token", "received")) == 20_000
    assert counts["received"] < 200  # only checksum collisions (1/256 of well-formed GS frames) get through


def test_libfuzzer_smoke_on_the_link_and_runtime(db, tmp_path):
    """A short run of the `make fuzz` target (libFuzzer + ASan/UBSan over nc_can_receive and nc_fc_step,
    asserting finite in-box commands and the link's rules against a model of them: nothing outside the window
    acts, no arm without the current token), from seed streams that reach the armed runtime and replay."""
    build = subprocess.run(["make", "-s", "-C", REPO / "firmware", "MODEL_DIR=../build/export/float",
                            "OUT=../build/firmware/float", "fuzz"], capture_output=True, text=True, timeout=300)
    assert build.returncode == 0, build.stderr
    frames.fuzz_seeds(tmp_path / "corpus", count=4)
    out = subprocess.run([REPO / "build" / "firmware" / "float" / "fuzz" / "nc_link_fuzz", "-runs=20000",
                          "-max_len=1300", "-seed=1", str(tmp_path / "corpus")], capture_output=True, text=True,
                         timeout=300, cwd=tmp_path)
    assert out.returncode == 0, out.stderr[-3000:]
    assert "Done 20000 runs" in out.stderr
