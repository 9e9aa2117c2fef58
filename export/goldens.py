"""The regression inputs of export.md section 4 and the goldens that pin their outputs.

Inputs (the same for every tier): seeded random observations at several scales, edge cases (zeros,
signed zeros, denormals, the clip limits, one feature at a time at its extremes), tiny-normal rows (partial
sums of the first layer in the subnormal range, where XLA:CPU's flush-to-zero decides the bits) and observations
recorded from evaluation rollouts of the shipped policy in its arena (stored in
tests/goldens/recorded_obs.f32, or recorded_obs_large.f32 for the large arena's pursuer, so the set does
not depend on this machine's simulator). int8 tiers take the same observations in Q16 plus raw int32
extremes.

`make goldens` (python -m netcatch.export.goldens, once per arena) rewrites tests/goldens/policy.json
(policy_large.json): the sha256 of the float outputs (batch-1 jax.jit, which the host C equals) and of
the int8 outputs (the numpy twin, which host C and QEMU equal), with the jax version, the checkpoint and
the export fingerprints they came from. Regenerating is deliberate: a changed hash means the deployed
arithmetic changed. The recorded observations are kept as they are (rollouts are not the same bits on every
machine, so recording them again elsewhere would change the inputs, not the arithmetic); `--re-record` records
them again on purpose.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
from pathlib import Path

import numpy as np

from netcatch import contracts
from netcatch import params as params_mod
from netcatch.export import exporter, fixed_point, float_actor
from netcatch.layout import write_atomic

GOLDEN_DIR = Path(__file__).resolve().parents[1] / "tests" / "goldens"
ARENAS = ("small", "large")


def recorded_name(arena: str) -> str:
    return "recorded_obs.f32" if arena == "small" else f"recorded_obs_{arena}.f32"


def golden_name(arena: str) -> str:
    return "policy.json" if arena == "small" else f"policy_{arena}.json"


RECORDED_N = 4096
RANDOM_N = 100_000
TINY_N = 2000
SEED = 20261214
OBS_SIZE = contracts.OBS_SIZE


def edge_cases(clip: float) -> np.ndarray:
    rows = [np.zeros(OBS_SIZE), -np.zeros(OBS_SIZE), np.full(OBS_SIZE, clip), np.full(OBS_SIZE, -clip),
            np.full(OBS_SIZE, 1e-40), np.full(OBS_SIZE, -1e-40), np.full(OBS_SIZE, np.finfo(np.float32).tiny)]
    for value in (clip, -clip, 1e3, -1e3, 0.5, -0.5, 1e-40):
        for k in range(OBS_SIZE):
            row = np.zeros(OBS_SIZE)
            row[k] = value
            rows.append(row)
    return np.asarray(rows, np.float32)


def random_obs(n: int, clip: float, seed: int = SEED) -> np.ndarray:
    rng = np.random.default_rng(seed)
    scales = np.array([0.01, 0.3, 1.0, 3.0, 10.0])
    normal = rng.normal(size=(n, OBS_SIZE)) * scales[rng.integers(0, len(scales), size=(n, 1))]
    uniform_rows = n // 4
    normal[:uniform_rows] = rng.uniform(-clip, clip, size=(uniform_rows, OBS_SIZE))
    return normal.astype(np.float32)


def tiny_normal_obs(n: int, clip: float, seed: int = SEED + 1) -> np.ndarray:
    """Rows whose first 1-3 features are tiny (normals in [2^-126, 2^-119), a subnormal now and then), so that the
    first layer's partial sums start subnormal, then values of two significant bits (1 or 1.5 times a power of two),
    whose products with the weights often fall on a rounding tie: a subnormal left in the sum breaks the tie, a
    flushed one does not (about 4 % of these rows told the kernel that did not flush its sums from XLA)."""
    rng = np.random.default_rng(seed)
    sign = rng.choice([-1.0, 1.0], size=(n, OBS_SIZE))
    tiny = np.ldexp(rng.uniform(1, 2, (n, OBS_SIZE)), rng.integers(-127, -119, (n, OBS_SIZE))) * sign
    two_bits = np.ldexp(rng.integers(2, 4, (n, OBS_SIZE)) / 2, rng.integers(-6, 3, (n, OBS_SIZE))) * sign
    lead = rng.integers(1, 4, size=(n, 1))
    rows = np.where(np.arange(OBS_SIZE) < lead, tiny, two_bits)
    return np.clip(rows, -clip, clip).astype(np.float32)


def regression_obs(directory: Path = GOLDEN_DIR, clip: float = 10.0, n_random: int = RANDOM_N,
                   arena: str = "small") -> np.ndarray:
    recorded = np.fromfile(directory / recorded_name(arena), np.float32).reshape(-1, OBS_SIZE)
    return np.concatenate([edge_cases(clip), recorded, random_obs(n_random, clip), tiny_normal_obs(TINY_N, clip)])


def int8_inputs(obs: np.ndarray) -> np.ndarray:
    extremes = np.array([[np.iinfo(np.int32).max] * OBS_SIZE, [np.iinfo(np.int32).min] * OBS_SIZE,
                         [1] * OBS_SIZE, [-1] * OBS_SIZE], np.int32)
    return np.concatenate([extremes, fixed_point.obs_to_q16(obs)])


def sha256(a: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(a).tobytes()).hexdigest()


def float_outputs(export_dir: Path, obs: np.ndarray, p: params_mod.Params) -> np.ndarray:
    """Batch-1 jax.jit outputs of the float policy in an export folder (its model.json weights)."""
    reference = float_actor.float_reference(exporter.load_float(export_dir), p)
    return np.stack([reference(o) for o in obs]).astype(np.float32)


def int8_outputs(export_dir: Path, inputs_q16: np.ndarray) -> np.ndarray:
    return fixed_point.forward(exporter.load_int8(export_dir), inputs_q16)


def record(checkpoint_path: Path, p: params_mod.Params, arena: str, n: int = RECORDED_N) -> np.ndarray:
    obs, _ = float_actor.calibration_observations(checkpoint_path, "pursuer", p, arena, 32, SEED)
    return obs[np.linspace(0, len(obs) - 1, n).astype(int)]


def main(argv: list[str] | None = None) -> int:
    import jax

    parser = argparse.ArgumentParser(prog="python -m netcatch.export.goldens", description=__doc__.split("\n\n")[0])
    parser.add_argument("--checkpoint", type=Path, required=True)
    parser.add_argument("--float-export", type=Path, required=True)
    parser.add_argument("--int8-export", type=Path, required=True)
    parser.add_argument("--arena", choices=ARENAS, default="small", help="the arena the checkpoint flies")
    parser.add_argument("--out", type=Path, default=GOLDEN_DIR)
    parser.add_argument("--re-record", action="store_true",
                        help="record the observations again (this machine's rollouts) instead of keeping them")
    args = parser.parse_args(argv)
    p = params_mod.load(None)
    args.out.mkdir(parents=True, exist_ok=True)
    recorded_path = args.out / recorded_name(args.arena)
    if args.re_record or not recorded_path.exists():
        recorded = record(args.checkpoint, p, args.arena)
        tmp = args.out / f".{recorded_name(args.arena)}.tmp"
        recorded.astype("<f4").tofile(tmp)
        tmp.replace(recorded_path)
    recorded = np.fromfile(recorded_path, "<f4").reshape(-1, OBS_SIZE)
    obs = regression_obs(args.out, p.task.observation_clip, arena=args.arena)
    f_out = float_outputs(args.float_export, obs, p)
    i_out = int8_outputs(args.int8_export, int8_inputs(obs))
    fingerprints = {v: json.loads((d / "model.json").read_text())["fingerprint"]
                    for v, d in (("float", args.float_export), ("int8", args.int8_export))}
    golden = {
        "arena": args.arena, "jax_version": jax.__version__,
        "checkpoint_sha256": hashlib.sha256(args.checkpoint.read_bytes()).hexdigest(),
        "export_fingerprints": fingerprints, "inputs": len(obs), "random_seed": SEED,
        "recorded_sha256": sha256(recorded), "float_outputs_sha256": sha256(f_out),
        "int8_outputs_sha256": sha256(i_out),
        "float_first_outputs_hex": [[float(v).hex() for v in row] for row in f_out[:4]],
        "int8_first_outputs": i_out[:4].tolist(),
    }
    write_atomic(args.out / golden_name(args.arena), json.dumps(golden, indent=1) + "\n")
    print(f"wrote {args.out / golden_name(args.arena)} and {args.out / recorded_name(args.arena)} "
          f"({len(obs):,} inputs per tier)", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
