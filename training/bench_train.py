"""`netcatch bench train`: PPO environment steps per second per configuration, with the roofline.

For each configuration one iteration is compiled and then --repeats iterations are timed (best
reported). The network FLOPs per environment step are counted from the layer sizes: per agent, the
rollout runs the actor once and the critic twice (value and truncation bootstrap), and every epoch
runs actor and critic forward and backward (backward = 2 x forward) on every sample. The roof is
the measured float32 throughput of a large dense matmul on this machine (jnp.dot, 4096 x 4096).
On a GPU the same command measures the GPU (`--configs paper` for the paper's setting).
"""

from __future__ import annotations

# JAX and the training modules are imported inside the functions that need them: `--help` and argument errors
# answer without loading them.
import argparse
import itertools
import json
import time
import typing
from pathlib import Path

from netcatch import params as params_mod
from netcatch.layout import write_atomic
from netcatch.training import bench_sim


def mlp_flops(sizes: list[int]) -> int:
    """Forward FLOPs of one sample through dense layers (2 per multiply-add)."""
    return sum(2 * a * b for a, b in itertools.pairwise(sizes))


def network_flops_per_env_step(cfg: typing.Any, obs_size: int, critic_size: int, n_agents: int) -> int:
    hidden = list(cfg.ppo.hidden)
    actor = mlp_flops([obs_size, *hidden]) + 2 * mlp_flops([hidden[-1], 4])
    critic = mlp_flops([critic_size, *hidden, 1])
    rollout = actor + 2 * critic
    update = cfg.ppo.epochs * 3 * (actor + critic)
    return n_agents * (rollout + update)


def matmul_flops_per_s(n: int = 4096, repeats: int = 5) -> float:
    import jax
    import jax.numpy as jnp

    a = jax.random.normal(jax.random.PRNGKey(0), (n, n), jnp.float32)
    f = jax.jit(lambda x: x @ x)
    jax.block_until_ready(f(a))
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(f(a))
        best = min(best, time.perf_counter() - t0)
    return 2 * n**3 / best


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="netcatch bench train", description=__doc__.split("\n\n")[0],
                                     epilog=__doc__.split("\n\n", 1)[1])
    parser.add_argument("--configs", nargs="+", default=["cpu", "paper"], help="configurations (default cpu paper)")
    parser.add_argument("--arena", choices=params_mod.ARENAS, default="small")
    parser.add_argument("--repeats", type=int, default=2, help="timed iterations per configuration")
    parser.add_argument("--json", type=Path, default=None, help="also write the results as JSON")
    args = parser.parse_args(argv)
    import jax

    from netcatch.training import configs, ppo, runs, train

    unknown = [c for c in args.configs if c not in configs.CONFIGS]
    if unknown:
        parser.error(f"unknown configuration(s) {unknown}; choose from {sorted(configs.CONFIGS)}")
    p = params_mod.load()
    machine = bench_sim.machine_description()
    roof = matmul_flops_per_s()
    print(f"machine: {machine['cpu']}, {machine['cores']} cores, jax {machine['jax_version']} on "
          f"{machine['jax_backend']} ({len(machine['devices'])} device(s)); dense matmul {roof / 1e9:.1f} GFLOP/s")
    results = []
    for name in args.configs:
        cfg = configs.CONFIGS[name]
        env = runs.make_env(p, cfg, args.arena)
        init, iteration = ppo.make_train(cfg.ppo, env)
        state = train.place_on_devices(init(jax.random.PRNGKey(0)))
        step = jax.jit(iteration)
        t0 = time.perf_counter()
        state, _ = step(state)
        jax.block_until_ready(state)
        compile_s = time.perf_counter() - t0
        best = float("inf")
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            state, _ = step(state)
            jax.block_until_ready(state)
            best = min(best, time.perf_counter() - t0)
        steps_s = cfg.ppo.steps_per_iteration / best
        flops = network_flops_per_env_step(cfg, env.obs_size, env.critic_size, env.n_agents)
        r = {"config": name, "env_steps_per_s": steps_s, "iteration_s": best, "compile_plus_first_s": compile_s,
             "network_flops_per_env_step": flops, "network_gflop_per_s": steps_s * flops / 1e9,
             "fraction_of_matmul": steps_s * flops / roof}
        results.append(r)
        print(f"{name:>6}: {steps_s:>10,.0f} env steps/s  ({best:.2f} s per iteration of "
              f"{cfg.ppo.steps_per_iteration:,} steps; first {compile_s:.1f} s)  network {flops / 1e6:.2f} MFLOP/step "
              f"= {r['network_gflop_per_s']:.1f} GFLOP/s, {100 * r['fraction_of_matmul']:.0f} % of matmul", flush=True)
    if args.json:
        write_atomic(args.json, json.dumps({"machine": machine, "matmul_flops_per_s": roof, "results": results},
                                           indent=2) + "\n")
    return 0
