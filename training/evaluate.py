"""`netcatch eval`: seeded episodes of one pursuer against one evader, and their metrics.

Episodes run batched (a chunk of environments at a time, vmapped, jitted, stopping as soon as
every episode of the chunk has ended). Episode i uses the key fold_in(PRNGKey(seed), i), so the
results do not depend on the chunk size. Metrics follow interception.md section 7.
"""

from __future__ import annotations

import argparse
import functools
import json
import platform
import sys
import time
import typing
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from tqdm import tqdm

from netcatch import __version__
from netcatch import params as params_mod
from netcatch.codegen import params_fingerprint
from netcatch.layout import OutputPathError, check_output_file, check_writable_folder, write_atomic
from netcatch.training import plots, policies, quadrotor, stats, task


def start_episodes(params: params_mod.Params, arena_name: str, pursuer: typing.Any, evader: typing.Any,
                   keys: typing.Any) -> tuple:
    """Reset a batch of episodes from their keys: (task state, obs, pursuer state, evader state, act keys)."""

    reset_keys = jax.vmap(lambda k: jax.random.fold_in(k, 0))(keys)
    act_keys = jax.vmap(lambda k: jax.random.fold_in(k, 1))(keys)
    state, obs = jax.vmap(lambda k: task.reset(params, arena_name, k))(reset_keys)
    return state, obs, pursuer.init(obs[:, 0]), evader.init(obs[:, 1]), act_keys


def advance_episodes(params: params_mod.Params, arena_name: str, pursuer: typing.Any, evader: typing.Any,
                     episodes: tuple, t: typing.Any) -> tuple[tuple, typing.Any]:
    """One 10 ms step of a batch: both policies act on their observations, the task steps."""

    state, obs, pol_p, pol_e, act_keys = episodes
    k = jax.vmap(lambda kk: jax.random.fold_in(kk, t))(act_keys)
    pol_p, a_p = pursuer.act(pol_p, obs[:, 0], k)
    pol_e, a_e = evader.act(pol_e, obs[:, 1], k)
    result = jax.vmap(lambda s, a: task.step(params, arena_name, s, a))(state, jnp.stack([a_p, a_e], 1))
    return (result.state, result.obs, pol_p, pol_e, act_keys), result


def episode_keys(seed: int, indices: typing.Any) -> typing.Any:
    """Episode i's key is fold_in(PRNGKey(seed), i), whatever batch it runs in."""

    base = jax.random.PRNGKey(seed)
    return jax.vmap(lambda i: jax.random.fold_in(base, i))(indices)


@functools.cache
def _chunk_program(params: params_mod.Params, arena_name: str) -> typing.Callable:
    """run_chunk(pursuer, evader, keys) -> (done reasons, steps until done), jitted once per process: the policies
    are pytrees and arguments (ppo.ActorPolicy), so their weights are the program's inputs, not its constants."""

    max_steps = params.episode_steps

    @jax.jit
    def run_chunk(pursuer: typing.Any, evader: typing.Any, keys: jax.Array) -> tuple[jax.Array, jax.Array]:
        b = keys.shape[0]
        start = start_episodes(params, arena_name, pursuer, evader, keys)
        carry = (start, jnp.zeros(b, jnp.int32), jnp.zeros(b, jnp.int32), jnp.int32(0))

        def cond(c: tuple) -> jax.Array:
            return (c[3] < max_steps) & jnp.any(c[1] == task.RUNNING)

        def body(c: tuple) -> tuple:
            eps, reason, length, t = c
            eps, result = advance_episodes(params, arena_name, pursuer, evader, eps, t)
            newly = (reason == task.RUNNING) & result.done
            return eps, jnp.where(newly, result.reason, reason), jnp.where(newly, t + 1, length), t + 1

        out = jax.lax.while_loop(cond, body, carry)
        return out[1], out[2]

    return run_chunk


def run_episodes(params: params_mod.Params, arena_name: str, pursuer: typing.Any, evader: typing.Any,
                 episodes: int, seed: int, chunk: int, progress: typing.Callable[[int], None] | None = None,
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Per-episode (done reason, steps until done)."""

    run_chunk = _chunk_program(params, arena_name)
    reasons, lengths = [], []
    for first in range(0, episodes, chunk):
        idx = jnp.arange(first, min(first + chunk, episodes))
        # Pad the last chunk to the full size so that it reuses the compiled program.
        padded = jnp.concatenate([idx, jnp.full(chunk - len(idx), idx[-1])]) if len(idx) < chunk else idx
        r, s = run_chunk(pursuer, evader, episode_keys(seed, padded))
        reasons.append(np.asarray(r)[: len(idx)])
        lengths.append(np.asarray(s)[: len(idx)])
        if progress:
            progress(len(idx))
    return np.concatenate(reasons), np.concatenate(lengths)


@functools.cache
def _record_program(params: params_mod.Params, arena_name: str) -> typing.Callable:
    """run(pursuer, evader, keys) of record_episodes, jitted once per process (as _chunk_program)."""

    @jax.jit
    def run(pursuer: typing.Any, evader: typing.Any, keys: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
        start = start_episodes(params, arena_name, pursuer, evader, keys)

        def body(carry: tuple, t: jax.Array) -> tuple[tuple, tuple[jax.Array, jax.Array, jax.Array]]:
            eps, alive = carry
            _, obs, pol_p, pol_e, act_keys = eps
            k = jax.vmap(lambda kk: jax.random.fold_in(kk, t))(act_keys)
            _, a_p = pursuer.act(pol_p, obs[:, 0], k)
            _, a_e = evader.act(pol_e, obs[:, 1], k)
            eps, result = advance_episodes(params, arena_name, pursuer, evader, eps, t)
            return (eps, alive & ~result.done), (obs, jnp.stack([a_p, a_e], 1), alive)

        alive0 = jnp.ones(keys.shape[0], bool)
        _, recorded = jax.lax.scan(body, (start, alive0), jnp.arange(params.episode_steps))
        return recorded

    return run


def record_episodes(params: params_mod.Params, arena_name: str, pursuer: typing.Any, evader: typing.Any,
                    episodes: int, seed: int) -> tuple[typing.Any, typing.Any, typing.Any]:
    """Whole seeded episodes with every step kept: observations (T, B, 2, 24), the actions both policies
    took (T, B, 2, 4) and alive (T, B), False from the step after an episode ended."""

    return _record_program(params, arena_name)(pursuer, evader, episode_keys(seed, jnp.arange(episodes)))


def record_trajectories(params: params_mod.Params, arena_name: str, pursuer: typing.Any, evader: typing.Any, seed: int,
                        count: int) -> dict[str, np.ndarray]:
    """Episodes 0..count-1 of `netcatch eval` with the same seed, step by step over the whole 10 s: positions, the
    net's axes, the distance to the net and the done reason (for the pictures of training/plots.py)."""

    arena = params.arena(arena_name)

    @jax.jit
    def run(keys: jax.Array) -> dict[str, jax.Array]:
        start = start_episodes(params, arena_name, pursuer, evader, keys)

        def body(eps: tuple, t: jax.Array) -> tuple[tuple, dict[str, jax.Array]]:
            eps, result = advance_episodes(params, arena_name, pursuer, evader, eps, t)
            drones = result.state.drones
            rot_p = quadrotor.quat_to_rotmat(drones.quaternion_wxyz[:, task.PURSUER])
            return eps, {"position": drones.position_m, "net_axis": rot_p[..., 0], "net_up": rot_p[..., 2],
                         "distance": result.net_distance_m, "reason": result.reason}

        initial = start[0].drones.position_m
        _, rec = jax.lax.scan(body, start, jnp.arange(params.episode_steps))
        rec["initial"] = initial
        return rec

    rec = {k: np.asarray(v) for k, v in run(episode_keys(seed, jnp.arange(count))).items()}
    rec["net_radius_m"] = np.asarray(arena.net_radius_m)
    return rec


# (spec, role, params, arena) -> policy: netcatch.policy_specs.load_policy (any spec, what the CLI passes) or
# training/runs.load_policy (heuristics and checkpoints); this module sits below both.
PolicyLoader = typing.Callable[[str, typing.Literal["pursuer", "evader"], params_mod.Params, str], typing.Any]


def evaluate(params: params_mod.Params, arena_name: str, pursuer_spec: str, evader_spec: str, episodes: int,
             seed: int, load_policy: PolicyLoader, chunk: int = 2000, show_progress: bool = True
             ) -> dict[str, typing.Any]:
    """Run a pairing (the specs read by `load_policy`) and return the JSON-ready metrics, with config, seed, timing
    and versions."""
    pursuer = load_policy(pursuer_spec, "pursuer", params, arena_name)
    evader = load_policy(evader_spec, "evader", params, arena_name)
    chunk = max(1, min(chunk, episodes))
    t0 = time.perf_counter()
    with tqdm(total=episodes, desc=f"{pursuer_spec} vs {evader_spec} ({arena_name})", unit="ep",
              disable=not show_progress, file=sys.stderr) as bar:
        reasons, lengths = run_episodes(params, arena_name, pursuer, evader, episodes, seed, chunk, bar.update)
    elapsed = time.perf_counter() - t0
    metrics = stats.summarise(reasons, lengths, params.dt_env_s, params.task.episode_s)
    env_steps = int(lengths.sum())
    metrics.update(
        arena=arena_name, pursuer=pursuer_spec, evader=evader_spec, seed=seed,
        elapsed_s=elapsed, env_steps=env_steps, env_steps_per_s=env_steps / elapsed,
        config={"params_fingerprint": params_fingerprint(params), "arena": params.arena(arena_name).__dict__,
                "task": params.task.__dict__, "randomisation_enabled": params.randomisation.enabled,
                "command_delay_s": params.delay.command_delay_s, "chunk": chunk},
        versions={"netcatch": __version__, "jax": jax.__version__, "python": platform.python_version()},
    )
    return metrics


def format_summary(m: dict[str, typing.Any]) -> str:
    def pct(name: str) -> str:
        lo, hi = m[f"{name}_rate_ci95"]
        return f"{100 * m[f'{name}_rate']:5.1f} % [{100 * lo:4.1f}, {100 * hi:4.1f}]"

    ttc_c = m["ttc_catches_mean_s"]
    lines = [
        f"{m['pursuer']} vs {m['evader']}, {m['arena']} arena, {m['episodes']} episodes, seed {m['seed']}",
        f"  catch          {pct('catch')}",
        f"  evade          {pct('evade')}   of which timeout {pct('timeout')}",
        f"  pursuer crash  {pct('pursuer_crash')}",
        f"  evader crash   {pct('evader_crash')}",
        f"  double crash   {pct('double_crash')}",
        f"  time to catch  {m['ttc_censored_mean_s']:.2f} +- {m['ttc_censored_std_s']:.2f} s (censored at 10 s); "
        f"over catches {'n/a' if ttc_c is None else f'{ttc_c:.2f} s'}",
        f"  {m['elapsed_s']:.1f} s, {m['env_steps_per_s']:,.0f} env steps/s",
    ]
    return "\n".join(lines)


def main(argv: list[str] | None, load_policy: PolicyLoader) -> int:
    """`netcatch eval`; `load_policy` reads --pursuer and --evader (netcatch/cli.py passes policy_specs')."""
    parser = argparse.ArgumentParser(prog="netcatch eval", description=__doc__.split("\n\n")[0])
    parser.add_argument("--arena", choices=params_mod.ARENAS, default="small")
    parser.add_argument("--pursuer", default="pp", help="pp, frpn, ppa (a training teacher) or a checkpoint path")
    parser.add_argument("--evader", default="hover", help="hover, apf or a checkpoint path")
    parser.add_argument("--episodes", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--chunk", type=int, default=2000, help="environments simulated at once (default 2000)")
    parser.add_argument("--json", type=Path, default=None, help="write the metrics as JSON (atomically)")
    parser.add_argument("--plot", type=Path, default=None,
                        help="write PNGs: the first --plot-episodes episodes and a time-to-catch histogram")
    parser.add_argument("--plot-episodes", type=int, default=4, help="episodes drawn with --plot (default 4)")
    parser.add_argument("--params", type=Path, default=None, help="parameter file (default: params.toml)")
    parser.add_argument("--airframe", choices=params_mod.AIRFRAMES, default="nominal",
                        help="the rate loop both drones fly: params.toml's [autopilot] and [delay] (nominal, the "
                             "default) or one fitted to a flight controller's ([airframe_betaflight])")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    args = parser.parse_args(argv)
    if args.episodes < 1 or args.chunk < 1:
        parser.error("--episodes and --chunk must be positive")
    try:
        # Where the results go is checked before the episodes run, so a wrong path costs nothing.
        if args.json:
            check_output_file(args.json, "--json")
        if args.plot:
            if args.plot.exists() and not args.plot.is_dir():
                raise OutputPathError(f"--plot {args.plot}: is a file; give a folder for the PNGs")
            check_writable_folder(args.plot, args.plot, "--plot")
        p = params_mod.load(args.params).airframe(args.airframe)
        metrics = evaluate(p, args.arena, args.pursuer, args.evader, args.episodes, args.seed, load_policy,
                           args.chunk, show_progress=not args.quiet)
    except (params_mod.ParamsError, policies.PolicyLoadError, OutputPathError) as err:
        print(f"netcatch eval: error: {err}", file=sys.stderr)
        return 2
    print(format_summary(metrics))
    try:
        if args.json:  # the metrics first: the plots re-run episodes and take longer
            write_atomic(args.json, json.dumps(metrics, indent=2) + "\n")
            print(f"wrote {args.json}")
        if args.plot:
            rec = record_trajectories(p, args.arena, load_policy(args.pursuer, "pursuer", p, args.arena),
                                      load_policy(args.evader, "evader", p, args.arena), args.seed,
                                      args.plot_episodes)
            for path in plots.write_plots(p, args.arena, args.pursuer, args.evader, rec, metrics, args.plot):
                print(f"wrote {path}")
    except OSError as err:
        print(f"netcatch eval: error: cannot write {err.filename or ''}: {err.strerror or err}", file=sys.stderr)
        return 2
    return 0
