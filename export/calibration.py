"""Stored calibration sets: the observations an export is calibrated on, recorded once per shipped checkpoint.

Why stored: the calibration set comes from evaluation rollouts of the float policy in the JAX simulator, and
XLA:CPU does not give the same float32 bits on every machine. It rewrites x / sqrt(y) (the quaternion
normalisation of every 1 ms step) as x * rsqrt(y) and lowers rsqrt to the CPU's approximate rsqrt instruction
(whose bits are the vendor's) plus Newton steps, one on AMD and two on Intel (xla/codegen/intrinsic/rsqrt.cc, in
the pinned jaxlib), and its FMA contraction follows the instruction set. The rollouts drift apart within a few
steps, and with them every scale, H and bias target of the int8 export. A set stored here makes the export the
same on every machine: the exporter takes it when the checkpoint's sha256, the role, the episodes and the seed
match, and rolls out on this machine otherwise.

A set is `<checkpoint stem>_<role>.f32` (raw little-endian float32, N x 24) with `<same>.json` beside it: its
provenance and the sha256 of the .f32 bytes, checked on every read. Recording is deliberate (the int8 tables follow
the set):

    python -m netcatch.export.calibration --checkpoint policies/small.ckpt [--role pursuer] [--episodes 64]
        [--seed 0] [--check]

The recording runs with XLA's platform-dependent math off (rsqrt as 1 / sqrt), so that another machine re-recording
it most likely gets the same bytes; --check re-runs the rollouts and says whether this machine does.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import sys
import typing
from pathlib import Path

import numpy as np

from netcatch import contracts
from netcatch import params as params_mod
from netcatch.codegen import params_fingerprint
from netcatch.export import float_actor
from netcatch.layout import write_atomic
from netcatch.machine import cpu_name

STORE = Path(__file__).resolve().parent / "calibration_sets"
FORMAT = "netcatch calibration set 1"
OBS_SIZE = contracts.OBS_SIZE
# The one XLA:CPU behaviour documented to differ between CPU vendors (rsqrt through the approximate instruction).
RECORD_XLA_FLAG = "--xla_cpu_enable_platform_dependent_math=false"


class CalibrationError(float_actor.ExportError):
    """A stored calibration set that cannot be used; the message names the file and the problem."""


def _sha256(obs: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(obs, "<f4").tobytes()).hexdigest()


def find(checkpoint_sha256: str, role: str, episodes: int, seed: int, store: Path | None = None) -> Path | None:
    """The JSON of the stored set recorded for this checkpoint, role, episodes and seed (in STORE unless given), or
    None."""
    store = STORE if store is None else store
    if not store.is_dir():
        return None
    for path in sorted(store.glob("*.json")):
        try:
            meta = json.loads(path.read_text())
        except (OSError, ValueError) as err:
            raise CalibrationError(f"{path}: unreadable calibration set description ({err})") from None
        if (isinstance(meta, dict) and meta.get("checkpoint_sha256") == checkpoint_sha256 and meta.get("role") == role
                and meta.get("episodes_per_opponent") == episodes and meta.get("seed") == seed):
            return path
    return None


def load(meta_path: Path) -> tuple[np.ndarray, dict[str, typing.Any]]:
    """The observations of a stored set and its provenance, after checking them against its description."""
    try:
        meta = json.loads(meta_path.read_text())
    except (OSError, ValueError) as err:
        raise CalibrationError(f"{meta_path}: unreadable calibration set description ({err})") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise CalibrationError(f"{meta_path}: not a {FORMAT!r}")
    data = meta_path.with_suffix(".f32")
    try:
        raw = data.read_bytes()
    except OSError as err:
        raise CalibrationError(f"{data}: cannot read the stored calibration set ({err.strerror or err})") from None
    obs = np.frombuffer(raw, "<f4")
    if obs.size != meta.get("samples", -1) * OBS_SIZE:
        raise CalibrationError(f"{data}: {len(raw)} bytes, not the {meta.get('samples')} x {OBS_SIZE} float32 "
                               f"observations {meta_path.name} describes")
    digest = hashlib.sha256(raw).hexdigest()
    if digest != meta.get("sha256"):
        raise CalibrationError(f"{data}: sha256 {digest[:16]} is not the {str(meta.get('sha256'))[:16]} "
                               f"{meta_path.name} pins: changed since it was recorded (record it again deliberately)")
    provenance = {k: v for k, v in meta.items() if k != "format"}
    provenance["source"] = f"stored calibration set {data.parent.name}/{data.name} ({meta['source']})"
    return obs.reshape(-1, OBS_SIZE).astype(np.float32), provenance


def observations(checkpoint_path: Path, checkpoint_sha256: str, role: str, p: params_mod.Params, arena: str,
                 episodes: int, seed: int, store: Path | None = None) -> tuple[np.ndarray, dict[str, typing.Any]]:
    """The calibration set of an export: the stored one where it was recorded, else rollouts on this machine."""
    meta_path = find(checkpoint_sha256, role, episodes, seed, store)
    if meta_path is not None:
        obs, provenance = load(meta_path)
        if provenance.get("arena") != arena:
            raise CalibrationError(f"{meta_path}: recorded in the {provenance.get('arena')} arena, the checkpoint "
                                   f"flies the {arena} one")
        return obs, provenance
    obs, provenance = float_actor.calibration_observations(checkpoint_path, role, p, arena, episodes, seed)
    provenance["sha256"] = _sha256(obs)
    provenance["reproducible"] = ("no: rolled out on this machine (XLA:CPU's float32 bits differ between CPUs); "
                                  "record a stored set for the same calibration on every machine")
    return obs, provenance


def record(checkpoint_path: Path, role: str, p: params_mod.Params, episodes: int, seed: int,
           store: Path | None = None) -> tuple[Path, np.ndarray]:
    """Roll out and store a calibration set (this process's XLA flags apply; main() sets RECORD_XLA_FLAG)."""
    import jax

    store = STORE if store is None else store
    actor = float_actor.load_actor(checkpoint_path, role, p)
    arena = actor.source["arena"]
    obs, provenance = float_actor.calibration_observations(checkpoint_path, role, p, arena, episodes, seed)
    obs = np.ascontiguousarray(obs, "<f4")
    meta = {"format": FORMAT, **provenance, "checkpoint": checkpoint_path.name,
            "checkpoint_sha256": actor.source["sha256"], "sha256": _sha256(obs),
            "recorded": {"jax_version": jax.__version__, "xla_flags": os.environ.get("XLA_FLAGS", ""),
                         "cpu": cpu_name(), "params_fingerprint": params_fingerprint(p)}}
    store.mkdir(parents=True, exist_ok=True)
    meta_path = store / f"{checkpoint_path.stem}_{role}.json"
    tmp = meta_path.with_name(f".{meta_path.stem}.f32.tmp")
    obs.tofile(tmp)
    tmp.replace(meta_path.with_suffix(".f32"))
    write_atomic(meta_path, json.dumps(meta, indent=1, sort_keys=True) + "\n")
    return meta_path, obs


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m netcatch.export.calibration",
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("--checkpoint", type=Path, required=True)
    parser.add_argument("--role", choices=("pursuer", "evader"), default="pursuer")
    parser.add_argument("--episodes", type=int, default=64, help="evaluation episodes per heuristic opponent")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--store", type=Path, default=None, help=f"folder of the stored sets (default {STORE})")
    parser.add_argument("--check", action="store_true",
                        help="roll out again and compare with the stored set instead of recording")
    args = parser.parse_args(argv)
    if "jax" in sys.modules:
        parser.error("run in a fresh process: XLA reads its flags when it starts")
    os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} {RECORD_XLA_FLAG}".strip()
    p = params_mod.load(None)
    try:
        if not args.check:
            meta_path, obs = record(args.checkpoint, args.role, p, args.episodes, args.seed, args.store)
            print(f"wrote {meta_path.with_suffix('.f32')} ({len(obs):,} observations) and {meta_path}")
            return 0
        actor = float_actor.load_actor(args.checkpoint, args.role, p)
        meta_path = find(actor.source["sha256"], args.role, args.episodes, args.seed, args.store)
        if meta_path is None:
            print(f"no stored set for {args.checkpoint} ({args.role}, {args.episodes} episodes, seed {args.seed})",
                  file=sys.stderr)
            return 2
        stored, _ = load(meta_path)
        fresh, _ = float_actor.calibration_observations(args.checkpoint, args.role, p, actor.source["arena"],
                                                     args.episodes, args.seed)
    except float_actor.ExportError as err:
        print(f"calibration: error: {err}", file=sys.stderr)
        return 2
    if fresh.shape == stored.shape and np.array_equal(fresh.view(np.uint32), stored.view(np.uint32)):
        print(f"this machine reproduces {meta_path.with_suffix('.f32').name} bit for bit ({len(fresh):,} observations)")
        return 0
    rows = min(len(fresh), len(stored))
    same = np.all(fresh[:rows].view(np.uint32) == stored[:rows].view(np.uint32), axis=1)
    first = int(np.argmin(same)) if not same.all() else rows
    print(f"this machine does not reproduce {meta_path.with_suffix('.f32').name}: {len(fresh):,} observations against "
          f"{len(stored):,}, the first differing one is row {first}")
    return 1


if __name__ == "__main__":
    sys.exit(main())
