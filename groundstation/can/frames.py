"""The CAN frame set of the flight-computer link (groundstation/can/netcatch.dbc, the one source of the
layout): encoding and decoding with cantools, the checksum and rolling counters, and the generator of the
C header the firmware's codec is built from (`make can`, build/include/netcatch_can.h).

Checksum (all frames): bitwise NOT of (sum of payload bytes 0..6 + id low byte + id high byte) mod 256.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass, field
from pathlib import Path

import cantools

from netcatch.codegen import write_atomic

DBC = Path(__file__).resolve().parent / "netcatch.dbc"
STATE_FRAMES = ("GS_OWN_POSITION", "GS_OWN_VELOCITY", "GS_OWN_ATTITUDE", "GS_OPPONENT_POSITION",
                "GS_OPPONENT_VELOCITY")


def database() -> cantools.database.can.Database:
    return cantools.database.load_file(str(DBC))


def checksum(frame_id: int, payload: bytes) -> int:
    return (~(sum(payload[:7]) + (frame_id & 0xFF) + ((frame_id >> 8) & 0xFF))) & 0xFF


def encode(db: cantools.database.can.Database, name: str, values: dict[str, float], counter: int) -> bytes:
    """Payload with COUNTER set and CHECKSUM computed over it."""
    msg = db.get_message_by_name(name)
    counter_bits = msg.get_signal_by_name("COUNTER").length
    data = bytearray(msg.encode({**values, "COUNTER": counter % (1 << counter_bits), "CHECKSUM": 0}, strict=True))
    data[7] = checksum(msg.frame_id, bytes(data))
    return bytes(data)


@dataclass
class LinkStats:
    received: int = 0
    bad_checksum: int = 0
    stale_counter: int = 0
    unknown_id: int = 0
    bad_length: int = 0
    last_counter: dict[int, int] = field(default_factory=dict)

    @property
    def dropped(self) -> int:
        return self.bad_checksum + self.stale_counter + self.unknown_id + self.bad_length


def decode(db: cantools.database.can.Database, frame_id: int, payload: bytes, stats: LinkStats) -> dict | None:
    """Signals of a valid frame, or None (counted) for an unknown id, a wrong length, a bad checksum or a
    counter that did not advance (a repeated or replayed frame)."""
    try:
        msg = db.get_message_by_frame_id(frame_id)
    except KeyError:
        stats.unknown_id += 1
        return None
    if len(payload) != msg.length:
        stats.bad_length += 1
        return None
    if payload[7] != checksum(frame_id, payload):
        stats.bad_checksum += 1
        return None
    values = msg.decode(payload, decode_choices=False, scaling=True)
    counter = int(values["COUNTER"])
    if stats.last_counter.get(frame_id) == counter:
        stats.stale_counter += 1
        return None
    stats.last_counter[frame_id] = counter
    stats.received += 1
    return values


def render_c_header(db: cantools.database.can.Database) -> str:
    lines = ["/* Generated from groundstation/can/netcatch.dbc by `make can`. Do not edit: change the DBC. */",
             "#ifndef NETCATCH_CAN_H", "#define NETCATCH_CAN_H", ""]
    for msg in db.messages:
        lines.append(f"#define NC_CAN_{msg.name}_ID 0x{msg.frame_id:03X}u")
        lines.append(f"#define NC_CAN_{msg.name}_DLC {msg.length}")
        for sig in msg.signals:
            if sig.byte_order != "little_endian":
                raise ValueError(f"{msg.name}.{sig.name}: only little-endian signals are supported")
            base = f"NC_CAN_{msg.name}_{sig.name}"
            lines += [f"#define {base}_START {sig.start}", f"#define {base}_LENGTH {sig.length}",
                      f"#define {base}_SIGNED {int(sig.is_signed)}",
                      f"#define {base}_SCALE ({float(sig.scale).hex()})",
                      f"#define {base}_OFFSET ({float(sig.offset).hex()})"]
        lines.append("")
    lines.append("#endif")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m netcatch.groundstation.can.frames",
                                     description="Write the C header of the DBC frame set.")
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args(argv)
    try:
        db = database()
    except Exception as err:  # cantools raises its own parse errors
        print(f"frames: error: {DBC}: {err}", file=sys.stderr)
        return 2
    write_atomic(args.out, render_c_header(db))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())


def fuzz_seeds(directory: Path, count: int = 8) -> list[Path]:
    """Valid frame streams (five state frames, an arm request, more states) as libFuzzer seeds, so that the
    fuzzer starts from inputs that reach the armed runtime and the policy."""
    import struct

    import numpy as np

    db = database()
    rng = np.random.default_rng(0)
    directory.mkdir(parents=True, exist_ok=True)
    paths = []
    for i in range(count):
        stream = b""
        for counter in range(4):
            p, v = rng.uniform(-3, 3, 3), rng.uniform(-2, 2, 3)
            values = {"GS_OWN_POSITION": {"PX": p[0], "PY": p[1], "PZ": p[2] + 2.5},
                      "GS_OWN_VELOCITY": {"VX": v[0], "VY": v[1], "VZ": v[2]},
                      "GS_OWN_ATTITUDE": {"QX": 0.0, "QY": 0.0, "QZ": float(rng.uniform(-0.5, 0.5))},
                      "GS_OPPONENT_POSITION": {"PX": -p[0], "PY": -p[1], "PZ": 2.0},
                      "GS_OPPONENT_VELOCITY": {"VX": 0.0, "VY": 0.0, "VZ": 0.0}}
            for name, signals in values.items():
                frame_id = db.get_message_by_name(name).frame_id
                stream += struct.pack("<IB", frame_id, 8) + encode(db, name, signals, counter)
            if counter == 0:
                control = {"REQUEST": 1, "SESSION_STATE": 2, "EPISODE": i, "HEARTBEAT": counter}
                stream += struct.pack("<IB", db.get_message_by_name("GS_CONTROL").frame_id, 8) + encode(
                    db, "GS_CONTROL", control, counter)
        path = directory / f"seed_{i}.bin"
        path.write_bytes(stream)
        paths.append(path)
    return paths
