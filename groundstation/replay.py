"""`netcatch gs replay LOG [--pursuer EXPORT_DIR]`: the recorded flight-computer inputs of a session (the states
in NC_POLICY_IO, exactly as decoded from the CAN frames) run again through a firmware policy runtime
(the export's kernel and firmware/core built into the SIL library), deterministically; each command is
quantised as the FC_COMMAND frame carries it and compared with the recorded one. The same policy gives zero
differences; another policy gives the list of differing steps.
"""

from __future__ import annotations

import argparse
import ctypes
import json
import sys
import typing
from pathlib import Path

import numpy as np

from netcatch import layout
from netcatch import params as params_mod
from netcatch.groundstation import analyse
from netcatch.groundstation import supervisor_states as ss
from netcatch.groundstation.can import frames
from netcatch.layout import write_atomic
from netcatch.sim_c import sil


def command_raw(db: typing.Any, command: typing.Sequence[float], motors: bool) -> tuple[int, ...]:
    """The FC_COMMAND frame's raw signal integers of a command (what the link can tell apart)."""
    data = frames.encode(db, "FC_COMMAND", {"THRUST": min(max(command[0], 0.0), 81.9),
                                            "WX": min(max(command[1], -8.192), 8.19),
                                            "WY": min(max(command[2], -8.192), 8.19),
                                            "WZ": min(max(command[3], -8.192), 8.19),
                                            "MOTORS_ENABLED": int(motors)}, 0)
    values = db.get_message_by_name("FC_COMMAND").decode(data, decode_choices=False, scaling=False)
    return tuple(int(values[k]) for k in ("THRUST", "WX", "WY", "WZ", "MOTORS_ENABLED"))


def replay(log_path: Path, pursuer_dir: Path | None, arena: str | None = None,
           params: params_mod.Params | None = None) -> dict[str, typing.Any]:
    """Replay the log through `pursuer_dir` (None: the shipped float export of the log's arena). The arena is the one
    the log was flown in; `arena` (--arena) and the export's arena must agree with it."""
    log, _, note = analyse.read_log(log_path)
    steps = [m for _, m in log.get("NC_POLICY_IO", []) if m.input_utime and m.mode == ss.FC_ACTIVE]
    if not steps:
        raise analyse.LogError(f"{log_path}: no active flight-computer steps with an input state in the log")
    arena, arena_note = analyse.resolve_arena(log, params or params_mod.load(None), log_path, arena)
    note = "; ".join(n for n in (note, arena_note) if n)
    if pursuer_dir is None:
        pursuer_dir = layout.export_dir(layout.shipped_export_folder(arena, "float"))
    try:
        sil.check_export(pursuer_dir, "pursuer", arena)  # a pursuer of another arena is refused here
    except sil.SilError as exc:
        raise ValueError(f"--pursuer: {exc} (the log was flown in the {arena} arena)") from exc
    lib = sil.library(pursuer_dir)
    dbl = ctypes.POINTER(ctypes.c_double)
    lib.nc_sil_replay_step.argtypes = [ctypes.c_int, dbl, dbl, ctypes.POINTER(ctypes.c_int)]
    lib.nc_sil_replay_step.restype = ctypes.c_int
    db = frames.database()
    command = np.zeros(4)
    motors = ctypes.c_int()
    differing = []
    for k, m in enumerate(steps):
        state = np.ascontiguousarray(m.state, np.float64)
        mode = lib.nc_sil_replay_step(int(k == 0), state.ctypes.data_as(dbl), command.ctypes.data_as(dbl),
                                      ctypes.byref(motors))
        recorded = command_raw(db, m.command, m.motors_enabled)
        replayed = command_raw(db, command, bool(motors.value))
        if recorded != replayed or mode != ss.FC_ACTIVE:
            differing.append({"step": k, "utime": m.utime, "recorded_raw": recorded, "replayed_raw": replayed,
                              "recorded": [round(x, 4) for x in m.command],
                              "replayed": [round(float(x), 4) for x in command], "mode": mode})
    return {"log": str(log_path), "arena": arena, "pursuer": str(pursuer_dir),
            "fingerprint": lib.nc_sil_policy_fingerprint().decode(),
            "steps": len(steps), "differing_steps": len(differing), "differences": differing, "note": note}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="netcatch gs replay", description=__doc__)
    ap.add_argument("log", type=Path)
    ap.add_argument("--pursuer", type=Path, default=None,
                    help="the export folder to replay through (default: the shipped float policy of the log's arena)")
    ap.add_argument("--arena", default=None, choices=params_mod.ARENAS,
                    help="the arena the log was flown in (default: the one the log shows; a mismatch is refused)")
    ap.add_argument("--params", default=None, help="parameter file (default: params.toml)")
    ap.add_argument("--json", type=Path, default=None, help="write the result here")
    ap.add_argument("--show", type=int, default=10, help="differing steps to print (default 10)")
    args = ap.parse_args(argv)
    try:
        result = replay(args.log, args.pursuer, args.arena, params_mod.load(args.params))
    except (analyse.LogError, ValueError, OSError) as exc:
        print(f"netcatch gs replay: {exc}", file=sys.stderr)
        return 1
    print(f"replayed {result['steps']} active steps of {args.log} ({result['arena']} arena) through "
          f"{result['pursuer']} (policy {result['fingerprint']}): {result['differing_steps']} differ")
    if result["note"]:
        print(f"note: {result['note']}")
    for d in result["differences"][: args.show]:
        print(f"  step {d['step']}: recorded {d['recorded']} replayed {d['replayed']}")
    if args.json:
        write_atomic(args.json, json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
