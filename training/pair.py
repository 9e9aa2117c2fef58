"""`netcatch pair`: one checkpoint holding the pursuer of one run and the evader of another.

A population's best responses are whole `netcatch train` runs, each trained for one side; the policy
pair to ship (the pursuer of one round, the evader of another) has to be one checkpoint, because the
evaluator, the exporter, the goldens and the ground station read both roles from one file. The
pursuer's agent slice (index 0 of every parameter and optimiser leaf) comes from `--pursuer`, the
evader's (index 1) from `--evader`; configuration, environment state and iteration are the
pursuer's run's, and the metadata names both sources by path, sha256 and iteration. Both must be of
one arena and one network shape. Written atomically; an existing --out is replaced only with --force.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import sys
import typing
from pathlib import Path

import jax
import numpy as np

from netcatch import params as params_mod
from netcatch.layout import OutputPathError, check_output_file
from netcatch.training import checkpoint

AGENT_INDEX = {"pursuer": 0, "evader": 1}  # the leading agent axis of TrainState.params and opt_state


class PairError(ValueError):
    """Two checkpoints that cannot be paired; the message names the problem."""


def _source(path: Path, meta: dict[str, typing.Any]) -> dict[str, typing.Any]:
    return {"path": str(path), "sha256": hashlib.sha256(path.read_bytes()).hexdigest(),
            "config": meta["config"]["name"], "iteration": meta["iteration"]}


def pair(pursuer: Path, evader: Path, out: Path, p: params_mod.Params) -> dict[str, typing.Any]:
    """Write to `out` the checkpoint of `pursuer`'s pursuer and `evader`'s evader; returns its metadata."""
    from netcatch.training import runs

    meta_p, _, state_p = runs.load_run(pursuer, p)
    meta_e, _, state_e = runs.load_run(evader, p)
    if meta_p["arena"] != meta_e["arena"]:
        raise PairError(f"{pursuer} was trained in the {meta_p['arena']} arena, {evader} in the {meta_e['arena']}")
    i = AGENT_INDEX["evader"]

    def take(from_pursuer: typing.Any, from_evader: typing.Any) -> np.ndarray:
        a, b = np.asarray(from_pursuer), np.asarray(from_evader)
        if a.shape != b.shape or a.dtype != b.dtype:
            raise PairError(f"{pursuer} and {evader} have different networks or optimisers (a leaf of shape "
                            f"{a.shape} {a.dtype} against {b.shape} {b.dtype})")
        return np.concatenate([a[:i], b[i:i + 1], a[i + 1:]])

    try:
        params = jax.tree_util.tree_map(take, state_p.params, state_e.params)
        opt_state = jax.tree_util.tree_map(take, state_p.opt_state, state_e.opt_state)
    except ValueError as err:  # tree_map's: the two trees differ in structure
        if isinstance(err, PairError):
            raise
        raise PairError(f"{pursuer} and {evader} have different networks or optimisers ({err})") from None
    meta = {**meta_p, "paired_from": {"pursuer": _source(pursuer, meta_p), "evader": _source(evader, meta_e)}}
    checkpoint.save(out, dataclasses.replace(state_p, params=params, opt_state=opt_state), meta)
    return meta


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="netcatch pair", description=__doc__.split("\n\n")[0],
                                     epilog=__doc__.split("\n\n", 1)[1],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--pursuer", type=Path, required=True, help="checkpoint whose pursuer to take")
    parser.add_argument("--evader", type=Path, required=True, help="checkpoint whose evader to take")
    parser.add_argument("--out", type=Path, required=True, help="checkpoint to write")
    parser.add_argument("--force", action="store_true", help="replace an existing --out")
    parser.add_argument("--params", type=Path, default=None, help="parameter file (default: params.toml)")
    args = parser.parse_args(argv)
    try:
        check_output_file(args.out)
        if args.out.exists() and not args.force:
            raise PairError(f"--out {args.out} exists: pass --force to replace it")
        for path in (args.pursuer, args.evader):
            if path.resolve() == args.out.resolve():
                raise PairError(f"--out {args.out} is one of the sources: write the pair to another file")
        meta = pair(args.pursuer, args.evader, args.out, params_mod.load(args.params))
    except (OutputPathError, PairError, params_mod.ParamsError, checkpoint.CheckpointError) as err:
        print(f"netcatch pair: error: {err}", file=sys.stderr)
        return 2
    src = meta["paired_from"]
    print(f"{args.out}: pursuer of {src['pursuer']['path']} (iteration {src['pursuer']['iteration']}), evader of "
          f"{src['evader']['path']} (iteration {src['evader']['iteration']}), {meta['arena']} arena")
    return 0
