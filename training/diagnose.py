"""`netcatch diagnose`: does PPO's policy gradient at a checkpoint carry signal, or is it noise?

From a training checkpoint (the whole training state: weights, environments, key) it runs the rollouts an
iteration would learn from, with the weights held fixed, and for each agent computes the policy gradient (the
gradient of ppo_loss's clipped surrogate at ratio 1: over the agent's samples, its normalised advantage times the
gradient of the action's log density) separately on two disjoint halves of the environments. The cosine between
the halves' gradients is near +1 when both halves point the same way (a gradient worth following) and near 0 when
each is mostly sampling noise. Its null: the same cosine with the advantages shuffled within each half, which
keeps every magnitude and removes what the advantages say about the actions. Beside it, the same split-half cosine
of the imitation term's gradient where the configuration has demonstrations.

It also measures what the rollout-end bootstrap gives the critic in the environments where a heuristic flies an
agent's opponent: the value with the heuristic's action against the value with the learned opponent's sampled
action (what ppo.py used before the fix), mean |difference| beside mean |value|.
"""

from __future__ import annotations

# JAX and the training modules are imported inside the functions that need them: `--help` and argument errors
# answer without loading them.
import argparse
import json
import sys
import typing
from pathlib import Path

import numpy as np

from netcatch import params as params_mod
from netcatch.layout import OutputPathError, check_output_file, write_atomic

if typing.TYPE_CHECKING:
    from netcatch.training import ppo


def _cosine(a: typing.Any, b: typing.Any) -> float:
    import jax
    import jax.numpy as jnp

    va = jnp.concatenate([x.ravel() for x in jax.tree_util.tree_leaves(a)])
    vb = jnp.concatenate([x.ravel() for x in jax.tree_util.tree_leaves(b)])
    return float(jnp.dot(va, vb) / (jnp.linalg.norm(va) * jnp.linalg.norm(vb) + 1e-30))


def _cosine_by_leaf(a: typing.Any, b: typing.Any) -> dict[str, float]:
    """The cosine of each weight array on its own (which layers carry a reproducible direction)."""
    import jax

    leaves_a = jax.tree_util.tree_flatten_with_path(a)[0]
    leaves_b = jax.tree_util.tree_leaves(b)
    return {"/".join(str(getattr(k, "key", k)) for k in path): _cosine(x, y)
            for (path, x), y in zip(leaves_a, leaves_b, strict=True)}


def _null_by_layer(sums: dict[str, typing.Any], shuffles: int) -> dict[str, list[float]]:
    """[mean, std] over the shuffles of each weight array's null cosine."""
    per = [_cosine_by_leaf(*sums[f"null{j}"]) for j in range(shuffles)]
    return {k: [float(np.mean([c[k] for c in per])), float(np.std([c[k] for c in per]))] for k in per[0]}


def diagnose(checkpoint_path: Path, p: params_mod.Params, rollouts: int, shuffles: int, seed: int,
             gamma: float | None = None, gae_lambda: float | None = None,
             progress: typing.Callable[[str], None] = lambda _: None) -> dict[str, typing.Any]:
    """The split-half gradient cosines (and their shuffled nulls) of both agents and the bootstrap difference;
    gamma / gae_lambda replace the checkpoint's in the advantages (None: its own)."""
    import jax
    import jax.numpy as jnp

    from netcatch.training import ppo, runs

    meta, cfg, state = runs.load_run(checkpoint_path, p)
    env = runs.make_env(p, cfg, meta["arena"])
    ppo_cfg = cfg.ppo.replace(gamma=cfg.ppo.gamma if gamma is None else gamma,
                              gae_lambda=cfg.ppo.gae_lambda if gae_lambda is None else gae_lambda)
    learner = ppo.make_learner(ppo_cfg, env)
    actor = learner.actor
    n_envs = cfg.ppo.num_envs
    collect = jax.jit(learner.collect)

    def half_gradients(actor_params: typing.Any, critic_params: typing.Any, agent_batch: dict, half: jax.Array,
                       advantage: jax.Array) -> tuple[typing.Any, typing.Any]:
        """(policy gradient, imitation gradient) of one agent over the samples of one half (weights 0/1): the
        gradients of ppo_loss's own policy and imitation terms, with the advantages given."""
        b = {**agent_batch, "mask": agent_batch["mask"] * half, "advantage": advantage}

        def term(name: str) -> typing.Callable:
            return lambda ap: ppo.ppo_loss(ap, critic_params, actor, learner.critic, b, ppo_cfg)[1][name]

        return jax.grad(term("policy_loss"))(actor_params), jax.grad(term("imitation_loss"))(actor_params)

    gradients = jax.jit(half_gradients)
    environment = jnp.arange(cfg.ppo.rollout_steps * n_envs) % n_envs  # batch rows are (step, environment)
    halves = [(environment < n_envs // 2).astype(jnp.float32), (environment >= n_envs // 2).astype(jnp.float32)]
    rng = np.random.default_rng(seed)
    agents = ("pursuer", "evader")
    sums = {name: {kind: [None, None] for kind in ("pg", "imitation", *[f"null{k}" for k in range(shuffles)])}
            for name in agents}
    samples = {name: [0, 0] for name in agents}
    bootstrap_diff, bootstrap_value, heuristic_rows = np.zeros(2), np.zeros(2), np.zeros(2)
    for r in range(rollouts):
        progress(f"rollout {r + 1}/{rollouts}")
        state, batch, _, _ = collect(state)
        diff, value, rows = bootstrap_difference(learner, env, state)
        bootstrap_diff, bootstrap_value, heuristic_rows = bootstrap_diff + diff, bootstrap_value + value, \
            heuristic_rows + rows
        for agent, name in enumerate(agents):
            actor_params, critic_params = (jax.tree_util.tree_map(lambda x, a=agent: x[a], state.params[net])
                                           for net in ("actor", "critic"))
            agent_batch = {k: v[:, agent] for k, v in batch.items()}
            advantage = np.asarray(agent_batch["advantage"])
            for h, half in enumerate(halves):
                samples[name][h] += int(jnp.sum(agent_batch["mask"] * half))
                pg, im = gradients(actor_params, critic_params, agent_batch, half, agent_batch["advantage"])
                nulls = []
                rows_h = np.flatnonzero(np.asarray(half) > 0)
                for _ in range(shuffles):
                    shuffled = advantage.copy()
                    shuffled[rows_h] = shuffled[rng.permutation(rows_h)]
                    nulls.append(gradients(actor_params, critic_params, agent_batch, half, jnp.asarray(shuffled))[0])
                for kind, g in (("pg", pg), ("imitation", im), *[(f"null{k}", n) for k, n in enumerate(nulls)]):
                    acc = sums[name][kind]
                    acc[h] = g if acc[h] is None else jax.tree_util.tree_map(jnp.add, acc[h], g)
    out: dict[str, typing.Any] = {"checkpoint": str(checkpoint_path), "config": cfg.name, "arena": meta["arena"],
                                  "iteration": meta["iteration"], "rollouts": rollouts,
                                  "gamma": ppo_cfg.gamma, "gae_lambda": ppo_cfg.gae_lambda,
                                  "samples_per_rollout": cfg.ppo.rollout_steps * n_envs}
    for agent, name in enumerate(agents):
        s = sums[name]
        nulls = [_cosine(*s[f"null{k}"]) for k in range(shuffles)]
        learns = min(samples[name]) > 0  # (an agent a stand-in flies everywhere has no gradient to measure)
        has_demonstrations = learns and cfg.pp_demonstrations != "none" and name == "pursuer"
        out[name] = {
            "samples_per_half": samples[name],
            "pg_cosine": _cosine(*s["pg"]) if learns else None,
            "pg_cosine_null_mean": float(np.mean(nulls)) if nulls and learns else None,
            "pg_cosine_null_std": float(np.std(nulls)) if nulls and learns else None,
            "pg_cosine_by_layer": _cosine_by_leaf(*s["pg"]) if learns else None,
            "pg_cosine_null_by_layer": _null_by_layer(s, shuffles) if nulls and learns else None,
            "imitation_cosine": _cosine(*s["imitation"]) if has_demonstrations else None,
            "bootstrap_heuristic_rows": int(heuristic_rows[agent]),
            "bootstrap_abs_value_difference": float(bootstrap_diff[agent] / max(heuristic_rows[agent], 1)),
            "bootstrap_abs_value": float(bootstrap_value[agent] / max(heuristic_rows[agent], 1)),
        }
    return out


def bootstrap_difference(learner: ppo.Learner, env: typing.Any, after: typing.Any
                         ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Summed over the environments where a heuristic flies an agent's opponent at the end of the rollout: |V with
    the heuristic's action - V with the learned opponent's sampled action|, |V|, and how many (per agent)."""
    import jax
    import jax.numpy as jnp

    from netcatch.training import envs, task

    key = jax.random.fold_in(after.key, 7)
    mean, log_std = jax.vmap(learner.actor.apply, in_axes=(0, 1), out_axes=1)(after.params["actor"], after.obs)
    sampled = jnp.tanh(mean + jnp.exp(log_std) * jax.random.normal(key, mean.shape, mean.dtype))
    flown = jax.vmap(env.critic_inputs)(after.env_state, sampled, sampled)
    arena = env.params.arena(env.arena_name)
    learned = jax.vmap(lambda s, a: task.critic_inputs(env.params, arena, s.task_state.drones, a))(after.env_state,
                                                                                                  sampled)

    def values(critic_in: jax.Array) -> jax.Array:
        return jax.vmap(learner.critic.apply, in_axes=(0, 1), out_axes=1)(after.params["critic"], critic_in)

    v_flown, v_learned = np.asarray(values(flown)), np.asarray(values(learned))
    mode = np.asarray(after.env_state.mode)
    # (the pursuer's opponent is the evader; where a snapshot flies it, which one this iteration drew is internal)
    heuristic = np.stack([mode == envs.HEURISTIC_EVADER, mode == envs.HEURISTIC_PURSUER], axis=1)
    diff = np.where(heuristic, np.abs(v_flown - v_learned), 0.0).sum(axis=0)
    value = np.where(heuristic, np.abs(v_flown), 0.0).sum(axis=0)
    return diff, value, heuristic.sum(axis=0).astype(float)


def format_report(r: dict[str, typing.Any]) -> str:
    lines = [f"{r['checkpoint']}: config {r['config']}, {r['arena']} arena, iteration {r['iteration']}; "
             f"{r['rollouts']} rollout(s) of {r['samples_per_rollout']:,} samples, weights fixed, advantages with "
             f"gamma {r['gamma']}, lambda {r['gae_lambda']}"]
    for name in ("pursuer", "evader"):
        a = r[name]
        if a["pg_cosine"] is None:
            lines.append(f"  {name}: no samples of its own (a heuristic or a snapshot flies it everywhere)")
            continue
        null = "" if a["pg_cosine_null_mean"] is None else \
            f" (shuffled advantages: {a['pg_cosine_null_mean']:+.3f} +- {a['pg_cosine_null_std']:.3f})"
        lines.append(f"  {name}: policy-gradient cosine between halves {a['pg_cosine']:+.3f}{null}, "
                     f"{a['samples_per_half'][0]:,} / {a['samples_per_half'][1]:,} samples")
        if a["imitation_cosine"] is not None:
            lines.append(f"  {name}: imitation-gradient cosine between halves {a['imitation_cosine']:+.3f}")
        if a["bootstrap_heuristic_rows"]:
            lines.append(f"  {name}: bootstrap where a heuristic flies the opponent ({a['bootstrap_heuristic_rows']} "
                         f"environments): |V(flown) - V(learned opponent's action)| "
                         f"{a['bootstrap_abs_value_difference']:.3f} against |V| {a['bootstrap_abs_value']:.3f}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="netcatch diagnose", description=__doc__.split("\n\n")[0],
                                     epilog=__doc__.split("\n\n", 1)[1],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--checkpoint", type=Path, required=True, help="a training checkpoint (netcatch train)")
    parser.add_argument("--rollouts", type=int, default=1, help="rollouts whose gradients are summed (default 1)")
    parser.add_argument("--shuffles", type=int, default=5, help="shuffles of the advantages for the null (default 5)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the shuffles")
    parser.add_argument("--gamma", type=float, default=None, help="discount of the advantages (default: the run's)")
    parser.add_argument("--gae-lambda", type=float, default=None,
                        help="GAE lambda of the advantages (default: the run's; 1 = Monte Carlo returns)")
    parser.add_argument("--json", type=Path, default=None, help="also write the figures as JSON (atomically)")
    parser.add_argument("--params", type=Path, default=None, help="parameter file (default: params.toml)")
    args = parser.parse_args(argv)
    if args.rollouts < 1 or args.shuffles < 0:
        parser.error("--rollouts must be at least 1 and --shuffles at least 0")
    for name, value in (("--gamma", args.gamma), ("--gae-lambda", args.gae_lambda)):
        if value is not None and not 0.0 <= value <= 1.0:
            parser.error(f"{name} must be between 0 and 1")
    from netcatch.training import checkpoint

    try:
        if args.json:
            check_output_file(args.json, "--json")
        if not args.checkpoint.is_file():
            raise checkpoint.CheckpointError(f"{args.checkpoint}: no such checkpoint file")
        report = diagnose(args.checkpoint, params_mod.load(args.params), args.rollouts, args.shuffles, args.seed,
                          args.gamma, args.gae_lambda, progress=lambda m: print(m, file=sys.stderr))
    except (params_mod.ParamsError, checkpoint.CheckpointError, OutputPathError) as err:
        print(f"netcatch diagnose: error: {err}", file=sys.stderr)
        return 2
    print(format_report(report))
    if args.json:
        write_atomic(args.json, json.dumps(report, indent=2) + "\n")
        print(f"wrote {args.json}")
    return 0
