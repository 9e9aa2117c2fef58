"""The physics bridge (groundstation/betaflight/nc_bf_bridge.c) against a stand-in for Betaflight's UDP side, plain
and under ASan/UBSan: what it sends for a state (FRD, Betaflight's layout), how it reads motor packets (order,
malformed and out-of-range ones counted and dropped, a silent Betaflight), and that it flies the model on them."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from netcatch import params as params_mod
from netcatch.groundstation.betaflight import bridge

from .conftest import REPO

STATE_PORT, MOTOR_PORT = 19003, 19002


def test_state_packet_is_frd_with_betaflights_layout():
    state = np.zeros(17)
    state[0:3] = [1.0, 2.0, 3.0]
    state[3:6] = [0.1, 0.2, 0.3]
    state[6:10] = [0.9, 0.1, 0.3, -0.2]  # (not normalised: passed through as given)
    state[10:13] = [0.5, -0.25, 2.0]
    packet = bridge.state_packet(state, [1.0, -2.0, 9.0], 4.5)
    assert packet[0] == 4.5
    assert list(packet[1:4]) == [0.5, 0.25, -2.0]       # body rates FLU -> FRD
    assert list(packet[4:7]) == [1.0, 2.0, -9.0]        # specific force FLU -> FRD
    assert list(packet[7:11]) == [0.9, 0.1, -0.3, 0.2]  # half a turn about x, body and world
    assert list(packet[11:14]) == [0.1, 0.2, 0.3] and list(packet[14:17]) == [1.0, 2.0, 3.0]
    assert packet[17] == pytest.approx(101325.0 * (1 - 2.25577e-5 * 3.0) ** 5.25588)


BRIDGE_PY = textwrap.dedent("""
    import json, socket, struct, sys, time
    import numpy as np
    from netcatch.groundstation.betaflight import bridge
    state_port, motor_port = int(sys.argv[1]), int(sys.argv[2])
    fc = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    fc.bind(("127.0.0.1", state_port))
    fc.settimeout(1.0)
    out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    result = {}

    def answer(seconds, payload):
        # Betaflight's side: one motor packet per state packet; the states it was sent
        packets, end = [], time.monotonic() + seconds
        while time.monotonic() < end:
            packets.append(struct.unpack("<18d", fc.recv(1024)))
            if payload is not None:
                out.sendto(payload, ("127.0.0.1", motor_port))
        return packets

    with bridge.Bridge([0.0, 0.0, 5.0, 0.0], 0.0008, 0.05, state_port=state_port, motor_port=motor_port) as b:
        b.start()
        held = answer(0.3, struct.pack("<4f", 0.1, 0.2, 0.3, 0.4))
        b.read()
        result["held"] = {"z": float(b.state[2]), "motors": b.motor_output.tolist(), "first": held[0],
                          "stamps": [p[0] for p in held[:5]], "n": len(held)}
        # malformed and out-of-range motor packets: counted, dropped, the last good outputs kept
        nan = float("nan")
        for bad in (b"\\x00" * 12, struct.pack("<4f", 0.5, nan, 0.5, 0.5), struct.pack("<4f", 0.5, 0.5, 1.5, 0.5),
                    struct.pack("<4f", -0.1, 0.5, 0.5, 0.5)):
            answer(0.05, bad)
        b.read()
        result["after_bad"] = {"motors": b.motor_output.tolist(), "bad": b.stats.bad_replies}
        # a silent Betaflight: every exchange misses its reply, the outputs are held
        missed = b.stats.missed_replies
        answer(0.2, None)
        b.read()
        result["silent_missed"] = b.stats.missed_replies - missed
        # flown: full output lifts it, none lets it fall
        b.fly()
        answer(0.3, struct.pack("<4f", 1.0, 1.0, 1.0, 1.0))
        b.read()
        result["full"] = {"z": float(b.state[2]), "vz": float(b.state[5])}
        # the state of an earlier time: climbing, 20 ms back it was lower by about vz * 20 ms
        now = time.monotonic()
        past, past_status = b.read_at(now - 0.02)
        newest, newest_status = b.read_at(now + 1.0)
        _, old_status = b.read_at(now - 10.0)
        result["read_at"] = {"dz": float(newest[2] - past[2]), "vz": float(newest[5]),
                             "status": [past_status, newest_status, old_status]}
        answer(0.5, struct.pack("<4f", 0.0, 0.0, 0.0, 0.0))
        b.read()
        result["none"] = {"vz": float(b.state[5]), "motor_speed": b.state[13:17].tolist()}
        b.hold()
        answer(0.1, struct.pack("<4f", 0.0, 0.0, 0.0, 0.0))
        b.read()
        result["held_again"] = {"v": b.state[3:6].tolist(), "w": b.state[10:13].tolist()}
        result["stats"] = b.stats.as_dict()
    print(json.dumps(result))
""")


@pytest.mark.parametrize("sanitised", [False, True])
def test_bridge_holds_reads_motor_packets_counts_bad_ones_and_flies(tmp_path, sanitised):
    script = tmp_path / "bridge.py"
    script.write_text(BRIDGE_PY)
    env = dict(os.environ)
    if sanitised:
        asan = subprocess.run(["gcc", "-print-file-name=libasan.so"], capture_output=True, text=True).stdout.strip()
        ubsan = subprocess.run(["gcc", "-print-file-name=libubsan.so"], capture_output=True, text=True).stdout.strip()
        env |= {"LD_PRELOAD": f"{asan} {ubsan}", "ASAN_OPTIONS": "detect_leaks=0", "UBSAN_OPTIONS": "halt_on_error=1",
                "NETCATCH_BF_BRIDGE_LIBRARY": str(bridge.LIBRARY.with_name("libnc_bf_bridge_sanitize.so"))}
    port = STATE_PORT + 10 * sanitised
    out = subprocess.run([sys.executable, str(script), str(port), str(port - 1)], capture_output=True, text=True,
                         timeout=120, cwd=REPO, env=env)
    assert out.returncode == 0 and "Sanitizer" not in out.stderr, out.stdout[-3000:] + out.stderr[-3000:]
    r = json.loads(out.stdout.strip().splitlines()[-1])
    print(r["stats"])
    held = r["held"]
    # Betaflight's packet [M2 FR, M3 RL, M4 FL, M1 RR] in our rotor order [FR, BL, BR, FL]
    assert held["motors"] == pytest.approx([0.1, 0.2, 0.4, 0.3]) and held["z"] == 5.0 and held["n"] > 200
    first = held["first"]
    gravity = params_mod.load().sim.gravity_m_s2  # held at rest: gravity's reaction, up, is -z in FRD
    assert first[4:7] == pytest.approx([0.0, 0.0, -gravity]) and first[7:11] == [1.0, 0.0, 0.0, 0.0]
    assert np.allclose(np.diff(held["stamps"]), 0.025)  # keeps the SITL's clock rate at 1 (nc_bf_bridge.c)
    # (one of the last bad packets may still be queued when after_bad is read)
    assert r["stats"]["bad_replies"] - 1 <= r["after_bad"]["bad"] <= r["stats"]["bad_replies"] and \
        r["after_bad"]["bad"] >= 4 and r["after_bad"]["motors"] == pytest.approx([0.1, 0.2, 0.4, 0.3])
    assert r["silent_missed"] > 100
    assert r["full"]["z"] > 5.3 and r["full"]["vz"] > 2.0  # thrust to weight 7: it climbs
    ra = r["read_at"]  # (the newest step may be a few ms after the read 20 ms back was asked for)
    assert ra["status"] == [0, 1, -1] and 0.015 * ra["vz"] < ra["dz"] < 0.03 * ra["vz"], ra
    assert r["none"]["vz"] < r["full"]["vz"] - 3.0 and max(r["none"]["motor_speed"]) < 100.0  # stopped, not idling
    assert r["held_again"]["v"] == [0.0, 0.0, 0.0] and r["held_again"]["w"] == [0.0, 0.0, 0.0]
    assert not r["stats"]["non_finite"] and r["stats"]["steps"] >= r["stats"]["exchanges"]


def test_bridge_refuses_a_bad_port_or_spawn():
    with pytest.raises(bridge.BridgeError, match="port"):
        bridge.Bridge([0.0, 0.0, 1.0, 0.0], 0.0008, 0.05, state_port=0)
    with pytest.raises(bridge.BridgeError, match="spawn"):
        bridge.Bridge([0.0, 0.0, float("nan"), 0.0], 0.0008, 0.05)
    with pytest.raises(bridge.BridgeError, match="timeout"):
        bridge.Bridge([0.0, 0.0, 1.0, 0.0], 2.0, 0.05)
    held = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    held.bind(("127.0.0.1", MOTOR_PORT + 100))
    try:
        with pytest.raises(bridge.BridgeError, match=str(MOTOR_PORT + 100)):
            bridge.Bridge([0.0, 0.0, 1.0, 0.0], 0.0008, 0.05, motor_port=MOTOR_PORT + 100)
    finally:
        held.close()
