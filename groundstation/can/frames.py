"""The CAN frame set of the flight-computer link (groundstation/can/netcatch.dbc, the one source of the
layout): encoding and decoding with cantools, the checksum and rolling counters, and the generator of the
C header the firmware's codec is built from (`make can`, build/include/netcatch_can.h).

Checksum (all frames): bitwise NOT of (sum of payload bytes 0..6 + id low byte + id high byte) mod 256.

Freshness (all frames, per id; the same rule as firmware/core/nc_can.c): a COUNTER of b bits, the id's baseline
`last` (the last accepted counter), d = (counter - last) mod 2^b: fresh iff 1 <= d <= window(b), window(b) =
min(CounterWindow of the DBC, 2^(b-1) - 1); d = 0 is a duplicate; every other d is stale (older, or too far
ahead). Duplicates and stale frames are counted and dropped. A receiver that resynchronises (the ground always)
takes a stale frame that directly follows the previous stale frame of its id (counter one higher) as fresh: two
in a row are a sender that ran ahead during a gap; a single late or replayed frame never moves the baseline.
"""

from __future__ import annotations

import argparse
import struct
import sys
import typing
from dataclasses import dataclass, field
from pathlib import Path

import cantools
import numpy as np

from netcatch.layout import write_atomic

DBC = Path(__file__).resolve().parent / "netcatch.dbc"
STATE_FRAMES = ("GS_OWN_POSITION", "GS_OWN_VELOCITY", "GS_OWN_ATTITUDE", "GS_OPPONENT_POSITION",
                "GS_OPPONENT_VELOCITY")


def database() -> cantools.database.can.Database:
    return cantools.database.load_file(str(DBC))


def counter_window(db: cantools.database.can.Database) -> int:
    """The DBC's CounterWindow attribute: how far ahead of the baseline a counter may be and still be fresh."""
    attribute = db.dbc.attributes.get("CounterWindow") if db.dbc is not None else None
    if attribute is None:
        raise ValueError('the DBC has no CounterWindow attribute (BA_ "CounterWindow" N;)')
    window = int(attribute.value)
    if not 1 <= window <= 127:
        raise ValueError(f"the DBC's CounterWindow {window} is outside 1..127")
    return window


def window(bits: int, counter_window_: int) -> int:
    """The window of a `bits`-bit counter: never more than half the counter's range, so that ahead and behind
    cannot be confused."""
    return min(counter_window_, (1 << (bits - 1)) - 1)


FRESH, DUPLICATE, STALE = "fresh", "duplicate", "stale"


def classify(last: int | None, counter: int, bits: int, counter_window_: int) -> str:
    """FRESH, DUPLICATE or STALE for a counter against the id's baseline (None: no baseline, fresh)."""
    if last is None:
        return FRESH
    d = (counter - last) % (1 << bits)
    if d == 0:
        return DUPLICATE
    return FRESH if d <= window(bits, counter_window_) else STALE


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
    """One receiver's counts and, per frame id, its baseline and resync candidate (the last stale counter)."""

    received: int = 0
    bad_checksum: int = 0
    duplicate_counter: int = 0
    stale_counter: int = 0
    unknown_id: int = 0
    bad_length: int = 0
    resyncs: int = 0
    last_counter: dict[int, int] = field(default_factory=dict)
    stale_last: dict[int, int] = field(default_factory=dict)

    @property
    def dropped(self) -> int:
        return self.bad_checksum + self.duplicate_counter + self.stale_counter + self.unknown_id + self.bad_length


def decode(db: cantools.database.can.Database, frame_id: int, payload: bytes, stats: LinkStats,
           resync: bool = True) -> dict | None:
    """Signals of a valid frame, or None, counted per kind: an unknown id, a wrong length, a bad checksum, a
    duplicate counter (equal to the id's baseline) or a stale one (outside the window: older, or too far ahead;
    the module docstring gives the rule). What that guarantees: no frame is returned twice, and none whose
    counter is behind the last returned one of its id by less than 2^bits - window. It does not authenticate:
    the checksum is no MAC, so anyone who can write to the bus can forge a fresh frame, and a recorded frame
    whose counter happens to lie within the window ahead of the baseline is fresh.

    resync: whether two stale frames in a row with consecutive counters take over as the new baseline (the
    second returned). The ground always resynchronises; the flight computer does so for its state frames only
    while its motors are off (nc_can.c), which tests pass as resync=False."""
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
    bits = msg.get_signal_by_name("COUNTER").length
    verdict = classify(stats.last_counter.get(frame_id), counter, bits, _window_of(db))
    if verdict == DUPLICATE:
        stats.duplicate_counter += 1
        return None
    if verdict == STALE:
        candidate = stats.stale_last.get(frame_id)
        if not (resync and candidate is not None and (counter - candidate) % (1 << bits) == 1):
            stats.stale_counter += 1
            stats.stale_last[frame_id] = counter
            return None
        stats.resyncs += 1
    stats.stale_last.pop(frame_id, None)
    stats.last_counter[frame_id] = counter
    stats.received += 1
    return values


def _window_of(db: cantools.database.can.Database) -> int:
    cached = getattr(db, "_netcatch_counter_window", None)
    if cached is None:
        cached = counter_window(db)
        db._netcatch_counter_window = cached  # read once per database: decode runs per frame
    return cached


def render_c_header(db: cantools.database.can.Database) -> str:
    lines = ["/* Generated from groundstation/can/netcatch.dbc by `make can`. Do not edit: change the DBC. */",
             "#ifndef NETCATCH_CAN_H", "#define NETCATCH_CAN_H", "",
             f"#define NC_CAN_COUNTER_WINDOW {counter_window(db)}", ""]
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
        header = render_c_header(db)
    except Exception as err:  # cantools raises its own parse errors; ours are ValueErrors naming the problem
        print(f"frames: error: {DBC}: {err}", file=sys.stderr)
        return 2
    write_atomic(args.out, header)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())


# Harness aids of firmware/fuzz/nc_link_fuzz.c, in the dlc byte of a seed record: write in the flight computer's
# current token, or the one before it (a replayed request), and a valid checksum; the dlc is the low five bits.
FUZZ_TOKEN_CURRENT, FUZZ_TOKEN_PREVIOUS, FUZZ_CHECKSUM = 0x80, 0x20, 0x40


def _seed_state_set(db: cantools.database.can.Database, rng: typing.Any, counter: int) -> bytes:
    """Five state frames of one counter value, as fuzz seed records (id u32 LE, dlc u8, 8 bytes)."""
    p, v = rng.uniform(-3, 3, 3), rng.uniform(-2, 2, 3)
    values = {"GS_OWN_POSITION": {"PX": p[0], "PY": p[1], "PZ": p[2] + 2.5},
              "GS_OWN_VELOCITY": {"VX": v[0], "VY": v[1], "VZ": v[2]},
              "GS_OWN_ATTITUDE": {"QX": 0.0, "QY": 0.0, "QZ": float(rng.uniform(-0.5, 0.5))},
              "GS_OPPONENT_POSITION": {"PX": -p[0], "PY": -p[1], "PZ": 2.0},
              "GS_OPPONENT_VELOCITY": {"VX": 0.0, "VY": 0.0, "VZ": 0.0}}
    return b"".join(struct.pack("<IB", db.get_message_by_name(name).frame_id, 8) + encode(db, name, signals, counter)
                    for name, signals in values.items())


def _seed_control(db: cantools.database.can.Database, request: int, aid: int, counter: int, episode: int) -> bytes:
    values = {"REQUEST": request, "ARM_TOKEN": 0, "SESSION_STATE": 2, "EPISODE": episode, "HEARTBEAT": counter % 256}
    return (struct.pack("<IB", db.get_message_by_name("GS_CONTROL").frame_id, 8 | aid)
            + encode(db, "GS_CONTROL", values, counter))


def fuzz_seeds(directory: Path, count: int = 8) -> list[Path]:
    """Frame streams as libFuzzer seeds, so that the fuzzer starts from inputs that reach the armed runtime, the
    policy and each freshness case: five state frames, an arm request echoing the token, more states (counters
    from a random start, so some wrap 255 -> 0), then by turns an older state set replayed, a disarm followed by
    the earlier arm replayed (the previous token), a duplicate set, a disarm and a far-ahead run (a resync while
    disarmed), a kill followed by an arm."""
    db = database()
    rng = np.random.default_rng(0)
    directory.mkdir(parents=True, exist_ok=True)
    paths = []
    for i in range(count):
        base, ctl = int(rng.integers(0, 256)), int(rng.integers(0, 256))
        sets = [_seed_state_set(db, rng, base + k) for k in range(4)]
        stream = sets[0] + _seed_control(db, 1, FUZZ_TOKEN_CURRENT, ctl, i) + b"".join(sets[1:])
        kind = i % 4
        if kind == 0:  # an older set after a newer one, then the live stream
            stream += sets[1] + _seed_state_set(db, rng, base + 4)
        elif kind == 1:  # disarm, then the arm replayed
            stream += (_seed_control(db, 2, FUZZ_TOKEN_CURRENT, ctl + 1, i)
                       + _seed_control(db, 1, FUZZ_TOKEN_PREVIOUS, ctl + 2, i) + _seed_state_set(db, rng, base + 4))
        elif kind == 2:  # a duplicate set; disarmed, a sender that ran 100 frames ahead
            stream += sets[3] + _seed_control(db, 2, FUZZ_TOKEN_CURRENT, ctl + 1, i) + b"".join(
                _seed_state_set(db, rng, base + 100 + k) for k in range(3))
        else:  # kill, then an arm (refused: the kill is latched)
            stream += (_seed_control(db, 3, 0, ctl + 1, i) + _seed_state_set(db, rng, base + 4)
                       + _seed_control(db, 1, FUZZ_TOKEN_CURRENT, ctl + 2, i) + _seed_state_set(db, rng, base + 5))
        path = directory / f"seed_{i}.bin"
        path.write_bytes(stream)
        paths.append(path)
    return paths
