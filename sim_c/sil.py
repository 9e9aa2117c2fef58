"""`netcatch sil`: whole episodes of the exported firmware policy in the loop with the C simulator.

The pursuer is an export folder (its firmware runtime: observation, policy, failsafe, called every
10 ms) or a heuristic (pp, frpn); the evader a heuristic (hover, apf) or an exported evader
(`netcatch export --role evader`, its kernel called every 10 ms on the evader's observation).
Episode i starts from the same spawn as episode i of `netcatch eval` with the same seed (task.reset
with the same key), so the two engines can be compared episode by episode. Metrics use the `netcatch eval` JSON schema.
"""

from __future__ import annotations

# JAX and the training modules are imported inside the functions that need them: `--help` and argument errors answer
# without them, and the ground station's processes call check_export at start-up without loading JAX.
import argparse
import ctypes
import hashlib
import json
import platform
import subprocess
import sys
import time
import typing
from pathlib import Path

import numpy as np

from netcatch import __version__
from netcatch import params as params_mod
from netcatch.codegen import params_fingerprint
from netcatch.export import exporter
from netcatch.layout import REPO, write_atomic
from netcatch.training import stats

BUILD = REPO / "build" / "sim_c"
FIRMWARE_KIND = -1
EXPORTED_EVADER_KIND = -2
STATE_COLUMNS = ("px", "py", "pz", "vx", "vy", "vz", "qw", "qx", "qy", "qz", "wx", "wy", "wz", "m1", "m2", "m3", "m4")
KINDS = {"pp": 0, "frpn": 1, "hover": 2, "apf": 3}
TRAJECTORY_COLUMNS = 42


class SilError(ValueError):
    """A SIL request that cannot run; the message names the problem."""


def check_export(directory: Path, role: str, arena: str) -> None:
    """Refuse a folder that is not one whole export (every file as its manifest lists it: the C build uses
    nc_model.h, the Python side model.json) of `role` in `arena`."""
    if not directory.is_dir():
        raise SilError(f"{role} {str(directory)!r} is neither a heuristic nor an export folder")
    if not exporter.is_export_dir(directory):
        raise SilError(f"{directory}: not an export folder (model.json, nc_model.h; run netcatch export)")
    try:
        exporter.verify_export(directory)
        source = json.loads((directory / "model.json").read_text())["source"]
        exported_arena, exported_role = source["arena"], source["role"]
    except exporter.ExportError as exc:
        raise SilError(str(exc)) from None
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise SilError(f"{directory / 'model.json'}: not an export's model.json ({exc!r})") from None
    if exported_arena != arena or exported_role != role:
        raise SilError(f"{directory}: exports the {exported_role} of the {exported_arena} arena, "
                       f"not the {role} of {arena}")


def library(pursuer_dir: Path | None, evader_dir: Path | None = None) -> ctypes.CDLL:
    """The SIL library: the firmware with an exported pursuer and/or an exported evader built in, or (neither)
    heuristics only."""
    if pursuer_dir is None and evader_dir is None:
        path = BUILD / "libnc_sim.so"
        make = ["make", "-s", "sim_c"]
    else:
        models = [(d / "nc_model.h").resolve() for d in (pursuer_dir, evader_dir) if d is not None]
        tag = hashlib.sha256(b"".join(m.read_bytes() for m in models)
                             + f"{pursuer_dir is not None}{evader_dir is not None}".encode()).hexdigest()[:12]
        out = BUILD / f"sil-{tag}"
        path = out / "libnc_sil.so"
        make = ["make", "-s", "-C", "sim_c", "sil", f"OUT={BUILD}", f"SIL_OUT={out}",
                f"MODEL_DIR={pursuer_dir.resolve() if pursuer_dir else ''}",
                f"EVADER_DIR={evader_dir.resolve() if evader_dir else ''}"]
        subprocess.run(["make", "-s", "header"], cwd=REPO, check=True, capture_output=True)
    result = subprocess.run(make, cwd=REPO, capture_output=True, text=True, timeout=600)
    if result.returncode != 0:
        raise SilError(f"building the SIL library failed:\n{result.stdout}{result.stderr}")
    lib = ctypes.CDLL(str(path))
    lib.nc_sil_episode.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.c_int, ctypes.POINTER(ctypes.c_double),
                                   ctypes.c_int, ctypes.POINTER(ctypes.c_double), ctypes.POINTER(ctypes.c_int)]
    lib.nc_sil_episode.restype = ctypes.c_int
    lib.nc_sil_policy_fingerprint.restype = ctypes.c_char_p
    return lib


def spawns(p: params_mod.Params, arena: str, episodes: int, seed: int) -> np.ndarray:
    """(episodes, 2, 4) [x, y, z, yaw] of pursuer and evader: the spawns `netcatch eval` uses."""
    import jax

    from netcatch.training import evaluate, task

    keys = evaluate.episode_keys(seed, np.arange(episodes))
    reset_keys = jax.vmap(lambda k: jax.random.fold_in(k, 0))(keys)
    state, _ = jax.jit(jax.vmap(lambda k: task.reset(p, arena, k)))(reset_keys)
    pos = np.asarray(state.drones.position_m, np.float64)
    q = np.asarray(state.drones.quaternion_wxyz, np.float64)
    yaw = 2.0 * np.arctan2(q[..., 3], q[..., 0])
    return np.concatenate([pos, yaw[..., None]], axis=-1)


def run(p: params_mod.Params, arena: str, pursuer: str, evader: str, episodes: int, seed: int,
        trajectory_episodes: int = 0) -> tuple[np.ndarray, np.ndarray, list[np.ndarray], str]:
    """Per-episode (reasons, steps), the first trajectories (steps + 1, 34) and the policy fingerprint."""
    pursuer_dir = None if pursuer in ("pp", "frpn") else Path(pursuer)
    evader_dir = None if evader in ("hover", "apf") else Path(evader)
    if pursuer in ("hover", "apf") or evader in ("pp", "frpn"):
        raise SilError(f"pursuer {pursuer!r} / evader {evader!r}: pursuers are pp, frpn or an export folder, "
                       "evaders hover, apf or an export folder")
    for directory, role in ((pursuer_dir, "pursuer"), (evader_dir, "evader")):
        if directory is not None:
            check_export(directory, role, arena)
    lib = library(pursuer_dir, evader_dir)
    kind = FIRMWARE_KIND if pursuer_dir is not None else KINDS[pursuer]
    evader_kind = EXPORTED_EVADER_KIND if evader_dir is not None else KINDS[evader]
    starts = spawns(p, arena, episodes, seed)
    reasons, lengths, trajectories = np.zeros(episodes, np.int32), np.zeros(episodes, np.int32), []
    buffer = np.zeros((p.episode_steps + 1, TRAJECTORY_COLUMNS), np.float64)
    steps = ctypes.c_int()
    dbl = ctypes.POINTER(ctypes.c_double)
    for i in range(episodes):
        spawn = np.ascontiguousarray(starts[i].reshape(8))
        keep = i < trajectory_episodes
        reason = lib.nc_sil_episode(int(arena == "large"), kind, evader_kind, spawn.ctypes.data_as(dbl), -1,
                                    buffer.ctypes.data_as(dbl) if keep else None, ctypes.byref(steps))
        if reason < 0:
            raise SilError(f"the SIL library refused episode {i} (pursuer {pursuer}, evader {evader})")
        reasons[i], lengths[i] = reason, steps.value
        if keep:
            trajectories.append(buffer[: steps.value + 1].copy())
    fingerprint = lib.nc_sil_policy_fingerprint().decode() if pursuer_dir is not None else pursuer
    return reasons, lengths, trajectories, fingerprint


def write_trajectories(directory: Path, trajectories: list[np.ndarray], dt_env_s: float) -> list[Path]:
    names = [f"{who}_{k}" for who in ("pursuer", "evader") for k in STATE_COLUMNS]
    names += [f"{who}_cmd_{k}" for who in ("pursuer", "evader") for k in ("c", "wx", "wy", "wz")]
    paths = []
    for i, traj in enumerate(trajectories):
        t = np.arange(len(traj)) * dt_env_s
        rows = ["t," + ",".join(names)] + [",".join(f"{x:.17g}" for x in (ti, *row)) for ti, row in zip(t, traj,
                                                                                                          strict=True)]
        path = directory / f"episode_{i:04d}.csv"
        write_atomic(path, "\n".join(rows) + "\n")
        paths.append(path)
    return paths


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="netcatch sil", description=__doc__.split("\n\n")[0],
                                     epilog=__doc__.split("\n\n", 1)[1],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--pursuer", required=True, help="export folder (netcatch export), pp or frpn")
    parser.add_argument("--evader", default="hover", help="hover, apf or an evader export folder")
    parser.add_argument("--arena", choices=params_mod.ARENAS, default="small")
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", type=Path, default=None, help="metrics (the netcatch eval schema), atomically")
    parser.add_argument("--trajectories", type=Path, default=None, help="folder for per-episode CSV trajectories")
    parser.add_argument("--trajectory-episodes", type=int, default=10, help="episodes written with --trajectories")
    args = parser.parse_args(argv)
    if args.episodes < 1:
        parser.error("--episodes must be positive")
    from netcatch.training import evaluate

    try:
        p = params_mod.load(None)
        t0 = time.perf_counter()
        reasons, lengths, trajs, fingerprint = run(p, args.arena, args.pursuer, args.evader, args.episodes,
                                                   args.seed, args.trajectory_episodes if args.trajectories else 0)
        elapsed = time.perf_counter() - t0
    except (SilError, params_mod.ParamsError, OSError) as err:
        print(f"netcatch sil: error: {err}", file=sys.stderr)
        return 2
    metrics: dict[str, typing.Any] = stats.summarise(reasons, lengths, p.dt_env_s, p.task.episode_s)
    env_steps = int(lengths.sum())
    metrics.update(arena=args.arena, pursuer=args.pursuer, evader=args.evader, seed=args.seed, engine="c-sil",
                   policy_fingerprint=fingerprint, elapsed_s=elapsed, env_steps=env_steps,
                   env_steps_per_s=env_steps / elapsed,
                   config={"params_fingerprint": params_fingerprint(p), "arena": p.arena(args.arena).__dict__,
                           "task": p.task.__dict__, "command_delay_s": p.delay.command_delay_s},
                   versions={"netcatch": __version__, "python": platform.python_version()})
    print(evaluate.format_summary(metrics))
    if args.trajectories:
        for path in write_trajectories(args.trajectories, trajs, p.dt_env_s):
            print(f"wrote {path}")
    if args.json:
        write_atomic(args.json, json.dumps(metrics, indent=2) + "\n")
        print(f"wrote {args.json}")
    return 0
