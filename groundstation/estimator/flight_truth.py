"""Extracts the normal-flight truth of a session log for the estimator's gate test (nc_estimator_test.cpp).

`python groundstation/estimator/flight_truth.py LOG OUT` writes every NC_VEHICLE_TRUTH message with `pinned`
false (the vehicle flying, not held at a spawn or after an episode's end) as a 16-byte little-endian record:
uint32 microseconds since the first record (the truth's own utime, so the vehicle process's timestamp jitter is
kept), float32 x, y, z in metres. Episodes are told apart by the time gaps between them. The committed
`flight_truth.bin` came from a `netcatch gs run --episodes 3` session of the shipped small-arena policies.
"""

from __future__ import annotations

import struct
import sys
from pathlib import Path

RECORD = struct.Struct("<Ifff")


def extract(log_path: Path, out_path: Path) -> int:
    """Writes the records; returns how many."""
    import lcm

    from netcatch.groundstation import messages

    nclcm = messages.types()
    records: list[tuple[int, float, float, float]] = []
    for event in lcm.EventLog(str(log_path), "r"):
        if event.channel != "NC_VEHICLE_TRUTH":
            continue
        m = nclcm.vehicle_truth_t.decode(event.data)
        if not m.pinned:
            records.append((m.utime, *m.position_m))
    if not records:
        raise ValueError(f"{log_path}: no flying NC_VEHICLE_TRUTH messages")
    t0 = records[0][0]
    out_path.write_bytes(b"".join(RECORD.pack(u - t0, x, y, z) for u, x, y, z in records))
    return len(records)


def main(argv: list[str]) -> int:
    if len(argv) != 2:
        print(__doc__, file=sys.stderr)
        return 2
    print(f"{extract(Path(argv[0]), Path(argv[1]))} records")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
