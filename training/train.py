"""`netcatch train`: competitive PPO of the pursuer and the evader, with checkpoints and logs.

Configurations: training/configs.py (`--config NAME`); why each one exists and what its runs measured:
docs/training.md, "Configurations".

RUN_DIR receives metrics.csv (one row per iteration), eval.csv (periodic evaluation against the
heuristics), the same scalars for TensorBoard in tensorboard/, and checkpoint.ckpt (atomic,
resumable bit for bit with --resume).
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import io
import os
import sys
import threading
import time
import typing
from pathlib import Path

import jax
import numpy as np
from tqdm import tqdm

from netcatch import params as params_mod
from netcatch.codegen import params_fingerprint
from netcatch.layout import write_atomic
from netcatch.training import checkpoint, evaluate, imitation, parallel, policies, ppo, runs, task
from netcatch.training.configs import CONFIGS, TrainConfig

CHECKPOINT_NAME = "checkpoint.ckpt"


def metadata(cfg: TrainConfig, arena: str, p: params_mod.Params, iteration: int) -> dict[str, typing.Any]:
    return {"kind": "netcatch-ppo", "config": cfg.to_dict(), "arena": arena, "iteration": iteration,
            "env_steps": iteration * cfg.ppo.steps_per_iteration, "git_commit": checkpoint.git_commit(),
            "jax_version": jax.__version__, "params_fingerprint": params_fingerprint(p)}


def evaluate_against_heuristics(run_ckpt: Path, p: params_mod.Params, arena: str, episodes: int,
                                seed: int) -> dict[str, float]:
    """Catch and pursuer-crash rates of the learned pursuer against Hover, APF and the learned evader, and of
    PP and FRPN against the learned evader."""
    learned = {role: runs.LearnedPolicy(run_ckpt, role, p, arena) for role in ("pursuer", "evader")}
    pairings = [(f"learned_vs_{e}", learned["pursuer"], policies.HeuristicPolicy(e, p, p.arena(arena)))
                for e in policies.EVADER_HEURISTICS]
    pairings.append(("learned_vs_learned", learned["pursuer"], learned["evader"]))
    pairings += [(f"{q}_vs_learned", policies.HeuristicPolicy(q, p, p.arena(arena)), learned["evader"])
                 for q in policies.PURSUER_HEURISTICS]
    out = {}
    for name, pursuer, evader in pairings:
        reasons, _ = evaluate.run_episodes(p, arena, pursuer, evader, episodes, seed, min(episodes, 500))
        out[f"{name}_catch"] = float(np.mean(reasons == task.CATCH))
        out[f"{name}_pursuer_crash"] = float(np.mean((reasons == task.PURSUER_CRASH) | (reasons == task.DOUBLE_CRASH)))
    return out


def place_on_devices(state: ppo.TrainState) -> ppo.TrainState:
    """Data parallelism: environments split over all local devices, everything else replicated.

    The jitted iteration is unchanged: XLA partitions the rollout by environment and all-reduces the
    gradients. Several hosts: call jax.distributed.initialize() first (see docs/training.md).
    """
    if len(jax.local_devices()) == 1:
        return state
    mesh = parallel.batch_mesh()
    per_env = {"env_state", "obs", "episode_return", "episode_length"}
    placed = {f.name: (parallel.shard_batch(getattr(state, f.name), mesh) if f.name in per_env
                       else parallel.replicate(getattr(state, f.name), mesh))
              for f in dataclasses.fields(state)}
    return state.replace(**placed)


def append_csv(path: Path, row: dict[str, typing.Any]) -> None:
    """Append a row under the file's header. A row with columns the file lacks (a run resumed by a newer
    netcatch) rewrites the file once, atomically, with the union of the columns: no value lands under
    another's header."""
    header: list[str] = []
    if path.exists():
        with path.open(newline="") as fh:
            header = next(csv.reader(fh), [])
    added = [k for k in row if k not in header]
    if header and added:
        with path.open(newline="") as fh:
            rows = list(csv.DictReader(fh))
        buffer = io.StringIO()
        writer = csv.DictWriter(buffer, fieldnames=header + added)
        writer.writeheader()
        writer.writerows([*rows, row])
        write_atomic(path, buffer.getvalue())
        return
    with path.open("a", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=header or list(row))
        if not header:
            writer.writeheader()
        writer.writerow(row)


def flat_metrics(m: dict[str, typing.Any]) -> dict[str, float]:
    out = {}
    for k, v in m.items():
        v = np.asarray(v)
        if v.ndim == 0:
            out[k] = float(v)
        else:
            for i, name in enumerate(("pursuer", "evader")[: v.shape[0]]):
                out[f"{name}_{k}"] = float(v[i])
    return out


def init_from_run(state: ppo.TrainState, cfg: TrainConfig, arena: str, source: Path,
                  p: params_mod.Params) -> ppo.TrainState:
    """A fresh TrainState carrying another run's networks and optimiser state (same arena; the same sizes, or
    narrower ones of the same depth, widened by ppo.widen to the same functions)."""
    meta, src_cfg, src = runs.load_run(source, p)
    narrow, wide = src_cfg.ppo.hidden, cfg.ppo.hidden
    if meta["arena"] != arena or len(narrow) != len(wide) or any(a > b for a, b in zip(narrow, wide, strict=True)):
        raise checkpoint.CheckpointError(f"{source}: networks {narrow} in the {meta['arena']} arena cannot start "
                                         f"'{cfg.name}' ({wide}) in {arena} (only the same arena, and layers as "
                                         "wide or wider, same depth)")
    return state.replace(params=ppo.widen(src.params, state.params),
                         opt_state=ppo.widen(src.opt_state, state.opt_state, fill_new_inputs_with_zero=False))


class StallWatchdog:
    """Ends the process (exit code 3, with a message naming the phase) when no progress is reported for
    `timeout_s`: XLA:CPU's thread-pool deadlock (docs/training.md, "Known XLA:CPU issue") parks every thread
    without an error, and would otherwise hold an unattended run, and the machine, forever. A checkpoint is
    never torn by this (checkpoint.save renames a complete file into place)."""

    EXIT_CODE = 3

    def __init__(self, timeout_s: float | None, checkpoint_path: Path) -> None:
        self.timeout_s, self.checkpoint_path = timeout_s, checkpoint_path
        self.phase, self.last = "start-up", time.monotonic()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._watch, name="stall-watchdog", daemon=True)

    def progress(self, phase: str) -> None:
        self.phase, self.last = phase, time.monotonic()

    def message(self, idle_s: float) -> str:
        again = (f"continue with --resume ({self.checkpoint_path} holds the last checkpoint)"
                 if self.checkpoint_path.exists() else "start it again (no checkpoint was written yet)")
        return (f"netcatch train: error: no progress for {idle_s:.1f} s after {self.phase} (the XLA:CPU thread-pool "
                f"deadlock of docs/training.md, or --stall-timeout-s too short); stopping: {again}")

    def _watch(self) -> None:
        assert self.timeout_s is not None
        while not self._stop.wait(min(self.timeout_s / 4, 30.0)):
            idle_s = time.monotonic() - self.last
            if idle_s > self.timeout_s:
                print("\n" + self.message(idle_s), file=sys.stderr, flush=True)
                os._exit(self.EXIT_CODE)

    def __enter__(self) -> StallWatchdog:
        if self.timeout_s:
            self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()


def train(cfg: TrainConfig, arena: str, out: Path, resume: bool, seed: int, p: params_mod.Params,
          max_iterations: int | None = None, show_progress: bool = True,
          init_from: Path | None = None, stall_timeout_s: float | None = None,
          pool: typing.Any = None) -> ppo.TrainState:
    """Train (or continue) a run in `out`. `stall_timeout_s`: see StallWatchdog (None: no watchdog). `pool`: the
    frozen actors of a fixed pool (cfg.ppo.snapshot_every_iterations 0), leading axes (K, agents), for a new run
    (a resumed one has them in its checkpoint)."""
    with StallWatchdog(stall_timeout_s, out / CHECKPOINT_NAME) as watchdog:
        return _train(cfg, arena, out, resume, seed, p, max_iterations, show_progress, init_from, watchdog, pool)


def _train(cfg: TrainConfig, arena: str, out: Path, resume: bool, seed: int, p: params_mod.Params,
           max_iterations: int | None, show_progress: bool, init_from: Path | None,
           watchdog: StallWatchdog, pool: typing.Any) -> ppo.TrainState:
    ckpt = out / CHECKPOINT_NAME
    init, step = runs.programs(cfg, arena, p)
    if resume:
        meta, saved_cfg, state = runs.load_run(ckpt, p)
        if saved_cfg != cfg or meta["arena"] != arena:
            raise checkpoint.CheckpointError(f"{ckpt}: was written by config '{saved_cfg.name}' in the "
                                             f"{meta['arena']} arena, not '{cfg.name}' in {arena}")
    else:
        if ckpt.exists():
            raise checkpoint.CheckpointError(f"{ckpt} exists: pass --resume to continue it, or another --out")
        state = init(jax.random.PRNGKey(seed))
        if init_from is not None:
            state = init_from_run(state, cfg, arena, init_from, p)
            if cfg.reset_log_std_on_init:
                state = state.replace(params={**state.params,
                                              "actor": ppo.reset_log_std(state.params["actor"], cfg.ppo)})
            (out / "init_from.txt").parent.mkdir(parents=True, exist_ok=True)
            (out / "init_from.txt").write_text(f"{init_from}\n")
        if cfg.imitation is not None:
            def log(message: str) -> None:
                watchdog.progress(message)
                if show_progress:
                    print(message, file=sys.stderr)

            state = imitation.warm_start(state, ppo.actor_of(cfg.ppo), p, arena, cfg.imitation, seed, log=log)
        if pool is not None:
            def shapes(tree: typing.Any) -> tuple[typing.Any, list[tuple[int, ...]]]:
                return jax.tree_util.tree_structure(tree), [np.shape(x) for x in jax.tree_util.tree_leaves(tree)]

            if shapes(pool) != shapes(state.pool):
                raise ValueError(f"the pool given does not have the shape of the pool of '{cfg.name}'")
            state = state.replace(pool=jax.tree_util.tree_map(jax.numpy.asarray, pool))
    out.mkdir(parents=True, exist_ok=True)
    state = place_on_devices(state)
    start = int(state.iteration)  # waits for the initialisation programs to finish
    watchdog.progress("initialisation")
    total = cfg.ppo.iterations if max_iterations is None else min(cfg.ppo.iterations, start + max_iterations)
    per_iter = cfg.ppo.steps_per_iteration
    from tensorboardX import SummaryWriter

    board = SummaryWriter(str(out / "tensorboard"))
    with board, tqdm(total=total * per_iter, initial=start * per_iter, unit="step", unit_scale=True, file=sys.stderr,
              disable=not show_progress, desc=f"train {cfg.name} {arena}") as bar:
        for it in range(start, total):
            t0 = time.perf_counter()
            state, metrics = step(state)
            flat = flat_metrics(jax.device_get(metrics))
            watchdog.progress(f"iteration {it + 1}")
            elapsed = time.perf_counter() - t0
            row = {"iteration": it + 1, "env_steps": (it + 1) * per_iter, "steps_per_s": per_iter / elapsed, **flat}
            append_csv(out / "metrics.csv", row)
            for key, value in row.items():
                if key not in ("iteration", "env_steps"):
                    board.add_scalar(f"train/{key}", value, row["env_steps"])
            bar.update(per_iter)
            bar.set_postfix(catch=f"{flat.get('catch_rate', 0):.2f}",
                            ret_p=f"{flat.get('pursuer_episode_return', 0):.1f}")
            last = it + 1 == total
            if (it + 1) % cfg.checkpoint_every_iterations == 0 or last:
                checkpoint.save(ckpt, state, metadata(cfg, arena, p, it + 1))
            if cfg.eval_every_iterations and ((it + 1) % cfg.eval_every_iterations == 0 or last):
                ev = evaluate_against_heuristics(ckpt, p, arena, cfg.eval_episodes, seed=1000 + it)
                watchdog.progress(f"the evaluation after iteration {it + 1}")
                append_csv(out / "eval.csv", {"iteration": it + 1, "env_steps": (it + 1) * per_iter, **ev})
                for key, value in ev.items():
                    board.add_scalar(f"eval/{key}", value, (it + 1) * per_iter)
                bar.write(f"eval @ {(it + 1) * per_iter:,} steps: "
                          + ", ".join(f"{k} {v:.2f}" for k, v in ev.items() if k.endswith("catch")))
    return state


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="netcatch train", description=__doc__.split("\n\n")[0],
                                     epilog=__doc__.split("\n\n", 1)[1],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--config", choices=sorted(CONFIGS), default="cpu")
    parser.add_argument("--arena", choices=params_mod.ARENAS, default="small")
    parser.add_argument("--out", type=Path, required=True, help="run folder (checkpoint, CSV logs)")
    parser.add_argument("--resume", action="store_true", help="continue the checkpoint in --out")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--iterations", type=int, default=None, help="stop after this many more iterations")
    parser.add_argument("--params", type=Path, default=None, help="parameter file (default: params.toml)")
    parser.add_argument("--init-from", type=Path, default=None,
                        help="start from another run's networks and optimiser state (e.g. policies/small.ckpt); "
                             "a config with a warm start (cpu_anchor) then re-teaches them")
    parser.add_argument("--stall-timeout-s", type=float, default=900.0,
                        help="stop with exit code 3 when nothing progresses for this long (an XLA:CPU deadlock, "
                             "docs/training.md); 0: never (default: %(default)s)")
    args = parser.parse_args(argv)
    if args.stall_timeout_s < 0:
        parser.error(f"--stall-timeout-s must be >= 0, not {args.stall_timeout_s}")
    try:
        p = params_mod.load(args.params)
        if args.init_from is not None and args.resume:
            raise checkpoint.CheckpointError("--init-from starts a new run; --resume continues one: pick one")
        train(CONFIGS[args.config], args.arena, args.out, args.resume, args.seed, p, args.iterations,
              init_from=args.init_from, stall_timeout_s=args.stall_timeout_s or None)
    except (params_mod.ParamsError, checkpoint.CheckpointError) as err:
        print(f"netcatch train: error: {err}", file=sys.stderr)
        return 2
    return 0
