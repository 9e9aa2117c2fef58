"""`netcatch diagnose step`: was the change a training run made to a policy a step uphill, or just a step?

From two checkpoints of the same networks (e.g. a run's warm start, `--ppo learning_rate=0`, and its end) it
plays seeded episodes of one side's policy against one opponent for: the policy before, after, the change
reversed (before - (after - before)), and random changes of the same size (Gaussian, each weight array's mean
|change| matched, `--perturbations` draws): each deterministic (tanh of the mean, as deployed and evaluated) and
stochastic (sampled as in training). The payoff is the population game's (training/population.py: the pursuer
wins where the evader is caught or crashes). A change that is worse than random ones of its size, and whose
reverse is better, points downhill: the training signal has a bias, not only noise (docs/training.md).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import typing
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from netcatch import params as params_mod
from netcatch.layout import OutputPathError, check_output_file, write_atomic
from netcatch.training import checkpoint, exploit, policies, population, ppo, runs

EPISODE_SEED = 3_000_000


@jax.tree_util.register_pytree_node_class
class SampledActorPolicy(ppo.ActorPolicy):
    """An actor as it acts in training: tanh of a sample of its Gaussian (one key per episode and step)."""

    def act(self, policy_state: typing.Any, obs: typing.Any, key: typing.Any) -> tuple[typing.Any, typing.Any]:
        mean, log_std = self.actor.apply(self.actor_params, obs)
        noise = jax.vmap(lambda k: jax.random.normal(k, mean.shape[-1:], mean.dtype))(key)
        return policy_state, jnp.tanh(mean + jnp.exp(log_std) * noise)


def probe(before: Path, after: Path, role: str, against: str, p: params_mod.Params, episodes: int,
          perturbations: int, seed: int, progress: typing.Callable[[str], None] = lambda m: None
          ) -> dict[str, typing.Any]:
    (meta_b, cfg_b, state_b), (meta_a, cfg_a, state_a) = (runs.load_run(path, p) for path in (before, after))
    if cfg_b.ppo.hidden != cfg_a.ppo.hidden or meta_b["arena"] != meta_a["arena"] or \
            cfg_b.ppo.state_independent_log_std != cfg_a.ppo.state_independent_log_std:
        raise checkpoint.CheckpointError(f"{before} and {after} hold different networks or arenas: nothing to compare")
    arena, index = meta_b["arena"], 0 if role == "pursuer" else 1
    opponent = population.load_member(against, population.other(role), p, arena)
    actor = ppo.actor_of(cfg_a.ppo)
    w_before, w_after = (jax.tree_util.tree_map(lambda x: np.asarray(x)[index], s.params["actor"])
                         for s in (state_b, state_a))
    rng = np.random.default_rng(seed)
    candidates = {"before": w_before, "after": w_after,
                  "reversed": jax.tree_util.tree_map(lambda b, a: 2 * b - a, w_before, w_after)}
    for k in range(perturbations):
        candidates[f"random_{k}"] = jax.tree_util.tree_map(
            lambda b, a: b + (rng.standard_normal(b.shape) * np.abs(a - b).mean() * math.sqrt(math.pi / 2)
                              ).astype(b.dtype), w_before, w_after)
    rows = {}
    for name, weights in candidates.items():
        row = {}
        for mode, kind in (("deterministic", ppo.ActorPolicy), ("stochastic", SampledActorPolicy)):
            flyer = kind(actor, weights, name)
            pursuer, evader = (flyer, opponent) if role == "pursuer" else (opponent, flyer)
            m = exploit.measure(p, arena, pursuer, evader, episodes, EPISODE_SEED + seed)
            row[mode] = {k: m[k] for k in ("pursuer_win_rate", "pursuer_win_rate_ci95", "catch_rate",
                                           "pursuer_crash_rate", "evader_crash_rate")}
        rows[name] = row
        progress(f"{name}: pursuer wins {row['deterministic']['pursuer_win_rate']:.1%} deterministic, "
                 f"{row['stochastic']['pursuer_win_rate']:.1%} stochastic")
    paths = jax.tree_util.tree_flatten_with_path(w_after)[0]
    change = {jax.tree_util.keystr(path): float(np.abs(a - b).mean())
              for (path, a), b in zip(paths, jax.tree_util.tree_leaves(w_before), strict=True)}
    return {"before": str(before), "after": str(after), "role": role, "against": against, "arena": arena,
            "episodes": episodes, "seed": seed, "mean_abs_change": change, "rows": rows}


def format_report(r: dict[str, typing.Any]) -> str:
    lines = [f"{r['role']} against {r['against']} ({r['arena']} arena, {r['episodes']} episodes each); "
             f"before {r['before']}, after {r['after']}",
             f"{'policy':<12}{'deterministic wins':>22}{'crash':>8}{'stochastic wins':>20}{'crash':>8}"]
    for name, row in r["rows"].items():
        d, s = row["deterministic"], row["stochastic"]
        lines.append(f"{name:<12}{d['pursuer_win_rate']:>22.1%}{d['pursuer_crash_rate']:>8.1%}"
                     f"{s['pursuer_win_rate']:>20.1%}{s['pursuer_crash_rate']:>8.1%}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="netcatch diagnose step", description=__doc__.split("\n\n")[0],
                                     epilog=__doc__.split("\n\n", 1)[1],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--before", type=Path, required=True, help="checkpoint before the change")
    parser.add_argument("--after", type=Path, required=True, help="checkpoint after it (the same networks)")
    parser.add_argument("--role", choices=("pursuer", "evader"), default="pursuer")
    parser.add_argument("--against", required=True, help="the opponent: a heuristic of the other side or a checkpoint")
    parser.add_argument("--episodes", type=int, default=1000, help="default: %(default)s")
    parser.add_argument("--perturbations", type=int, default=3, help="random changes of the same size (default 3)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", type=Path, default=None, help="also write the figures as JSON (atomically)")
    parser.add_argument("--params", type=Path, default=None, help="parameter file (default: params.toml)")
    args = parser.parse_args(argv)
    if args.episodes < 1 or args.perturbations < 0:
        parser.error("--episodes must be >= 1 and --perturbations >= 0")
    try:
        if args.json:
            check_output_file(args.json, "--json")
        for path in (args.before, args.after):
            if not path.is_file():
                raise checkpoint.CheckpointError(f"{path}: no such checkpoint file")
        report = probe(args.before, args.after, args.role, args.against, params_mod.load(args.params), args.episodes,
                       args.perturbations, args.seed, progress=lambda m: print(m, file=sys.stderr))
    except (params_mod.ParamsError, checkpoint.CheckpointError, OutputPathError, policies.PolicyLoadError) as err:
        print(f"netcatch diagnose step: error: {err}", file=sys.stderr)
        return 2
    print(format_report(report))
    if args.json:
        write_atomic(args.json, json.dumps(report, indent=2) + "\n")
        print(f"wrote {args.json}")
    return 0
