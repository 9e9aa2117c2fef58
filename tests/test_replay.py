"""Replay exactness (the reliability issue, item 8): NC_POLICY_IO logs the state the firmware flew on as decoded
back from the CAN frames (fc_link.decoded_state); replay feeds it to the runtime again. That decode must equal
the firmware's own bit for bit, w restored from x, y, z included: the firmware's nc_can.c (through nc_can_tool
receive) against decoded_state on random attitudes. Before, w was computed in double and rounded once, which
differed from the firmware's float32 arithmetic by one ulp on some attitudes: the replayed command then differed
by a frame quantum now and then (1 step in 1,532 of a session)."""

from __future__ import annotations

import struct
import subprocess
from pathlib import Path

import numpy as np
import pytest

from netcatch.groundstation import fc_link
from netcatch.groundstation.can import frames

REPO = Path(__file__).resolve().parents[1]
TOOL = REPO / "build" / "firmware" / "float" / "host" / "nc_can_tool"


def firmware_decode(payloads: list[tuple[int, bytes]], path: Path) -> np.ndarray:
    path.write_bytes(b"".join(struct.pack("<IB", frame_id, 8) + data for frame_id, data in payloads))
    out = subprocess.run([str(TOOL), "receive", str(path)], capture_output=True, text=True, check=True).stdout
    line = next(x for x in out.splitlines() if x.startswith("state"))
    return np.array([float(v) for v in line.split()[1:]], np.float32)


@pytest.mark.skipif(not TOOL.exists(), reason="make firmware builds nc_can_tool")
def test_logged_state_is_the_firmwares_decode_bit_for_bit(tmp_path):
    db = frames.database()
    rng = np.random.default_rng(7)
    mismatches = []
    for k in range(300):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        estimate = type("E", (), {"quaternion_wxyz": q, "position_m": rng.uniform(-4, 4, 3),
                                  "velocity_m_s": rng.uniform(-8, 8, 3)})()
        evader = type("V", (), {"position_m": rng.uniform(-4, 4, 3), "velocity_m_s": rng.uniform(-4, 4, 3)})()
        payloads = [(db.get_message_by_name(name).frame_id, frames.encode(db, name, values, 0))
                    for name, values in fc_link.state_frames(estimate, evader)]
        logged = np.array(fc_link.decoded_state(db, payloads), np.float32)  # as policy_io_t's float[16] holds it
        flown = firmware_decode(payloads, tmp_path / "frames.bin")
        if logged.tobytes() != flown.tobytes():
            mismatches.append((k, logged - flown))
    assert mismatches == []
