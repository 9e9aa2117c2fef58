"""`netcatch bench sim`: throughput of the batched two-drone 10 ms step, with its roofline.

A two-drone step is one environment step of the pursuit-evasion task: both drones advance 10 ms,
i.e. 10 inner (1 ms) steps each. The benchmark steps B environments (2B drones) with varied
near-hover commands through a jitted `lax.scan` of --steps environment steps, and reports the best
of --repeats timed calls after a warm-up call (compile excluded, reported separately).

Roofline: FLOPs per drone inner step are counted from the jaxpr of one inner step; the bytes are
what the batched step must move at least (state in and out of memory once per 10 ms step). The
peak FLOP/s is an estimate from the CPU's vector width, core count and clock; the bandwidth is a
measured numpy copy. The same script runs on a GPU (`jax.devices()` picks it) and across several
devices (`--shard`, the batch split over all local devices).
"""

from __future__ import annotations

# JAX is imported inside the functions that need it: `--help` and argument errors answer without loading it.
import argparse
import json
import os
import platform
import sys
import time
import typing
from pathlib import Path

import numpy as np

from netcatch import params as params_mod
from netcatch.layout import write_atomic
from netcatch.machine import cpu_info

DEFAULT_ENVS = (1, 64, 1024, 8192)
ARITHMETIC = {"add", "sub", "mul", "div", "neg", "abs", "max", "min", "sign", "square",
              "lt", "gt", "le", "ge", "select_n", "clamp", "integer_pow"}
TRANSCENDENTAL = {"sqrt", "rsqrt", "sin", "cos", "exp", "log", "tanh", "pow"}


def count_inner_step_ops(params: params_mod.Params) -> tuple[int, int]:
    """(arithmetic FLOPs, transcendental ops) of one drone inner step, from its jaxpr."""
    import jax

    from netcatch.training import quadrotor

    state = quadrotor.make_state(params)
    jaxpr = jax.make_jaxpr(lambda s, c: quadrotor.physics_step(params, s, c))(state, quadrotor.hover_command(params))
    flops = trans = 0

    def visit(jp: typing.Any) -> None:
        nonlocal flops, trans
        for eqn in jp.eqns:
            size = int(np.prod(eqn.outvars[0].aval.shape)) if eqn.outvars else 0
            name = eqn.primitive.name
            if name in ARITHMETIC:
                flops += size * (2 if name == "clamp" else 1)
            elif name in TRANSCENDENTAL:
                trans += size
            for value in eqn.params.values():  # nested jaxprs (pjit-wrapped jnp functions)
                inner = getattr(value, "jaxpr", value)
                if hasattr(inner, "eqns"):
                    visit(inner)

    visit(jaxpr.jaxpr)
    return flops, trans


def state_bytes_per_drone(params: params_mod.Params, itemsize: int) -> int:
    """Bytes one drone's state occupies: what a 10 ms step must read and write at least."""
    kinematic = 3 + 3 + 4 + 3 + 4
    history = params.max_command_delay_steps * 4
    plant = 1 + 3 + 1 + 1 + 1 + 1
    return (kinematic + history + plant) * itemsize


def machine_description() -> dict[str, typing.Any]:
    import jax

    info = cpu_info()
    cpu, mhz, flags = info.name, info.mhz, info.flags
    cores = os.cpu_count() or 1
    lanes_f32 = 16 if "avx512f" in flags else 8 if "avx2" in flags or "avx" in flags else 4
    fma = 2 if "fma" in flags else 1
    # Two vector FMA pipes per core is typical for current x86 server cores (an estimate).
    peak = cores * (mhz or 0.0) * 1e6 * lanes_f32 * fma * 2 if mhz else None
    return {
        "cpu": cpu,
        "cores": cores,
        "cpu_mhz": mhz,
        "simd_f32_lanes": lanes_f32,
        "peak_f32_flops_estimate": peak,
        "jax_backend": jax.default_backend(),
        "devices": [str(d) for d in jax.devices()],
        "jax_version": jax.__version__,
        "python": platform.python_version(),
    }


def copy_bandwidth_bytes_s(megabytes: int = 256) -> float:
    """Measured read+write bandwidth of a large numpy copy (best of 5)."""
    src = np.ones(megabytes * 2**20 // 4, np.float32)
    dst = np.empty_like(src)
    best = float("inf")
    for _ in range(5):
        t0 = time.perf_counter()
        np.copyto(dst, src)
        best = min(best, time.perf_counter() - t0)
    return 2 * src.nbytes / best


def bench_envs(params: params_mod.Params, n_envs: int, steps: int, repeats: int,
               float64: bool, shard: bool) -> dict[str, float]:
    import jax
    import jax.numpy as jnp

    from netcatch.training import parallel, precision, quadrotor

    dtype = precision.model_dtype(float64)
    n_drones = 2 * n_envs
    key = jax.random.PRNGKey(n_envs)
    single = quadrotor.make_state(params, dtype=dtype)
    state = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (n_drones, *x.shape)), single)
    hover = quadrotor.hover_command(params, dtype)
    # Varied, mildly aggressive commands so that no lane sits in an exact equilibrium.
    commands = hover + jax.random.normal(key, (n_drones, 4), dtype) * jnp.asarray([2.0, 1.0, 1.0, 0.5], dtype)
    if shard:
        state, commands = parallel.shard_batch((state, commands))

    @jax.jit
    def run(state: quadrotor.QuadState, commands: jax.Array) -> quadrotor.QuadState:
        def body(s: quadrotor.QuadState, _: None) -> tuple[quadrotor.QuadState, None]:
            return quadrotor.step(params, s, commands), None

        return jax.lax.scan(body, state, None, length=steps)[0]

    t0 = time.perf_counter()
    out = jax.block_until_ready(run(state, commands))
    compile_s = time.perf_counter() - t0
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = jax.block_until_ready(run(out, commands))
        best = min(best, time.perf_counter() - t0)
    env_steps_s = n_envs * steps / best
    return {
        "envs": n_envs,
        "two_drone_steps_per_s": env_steps_s,
        "drone_inner_steps_per_s": env_steps_s * 2 * params.sim.inner_steps_per_env_step,
        "compile_plus_first_call_s": compile_s,
        "best_call_s": best,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="netcatch bench sim",
        description=typing.cast(str, __doc__).split("\n\n", 1)[0].split(": ", 1)[1],
        epilog=typing.cast(str, __doc__).split("\n\n", 1)[1],
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--envs", type=int, nargs="+", default=list(DEFAULT_ENVS),
                        help="environment counts (two drones each); default 1 64 1024 8192")
    parser.add_argument("--steps", type=int, default=100, help="10 ms steps per timed call (default 100)")
    parser.add_argument("--repeats", type=int, default=5, help="timed calls per size, best reported")
    parser.add_argument("--float64", action="store_true", help="run the model in float64")
    parser.add_argument("--shard", action="store_true", help="split the batch over all local devices")
    parser.add_argument("--json", type=Path, default=None, help="also write the results as JSON")
    parser.add_argument("--params", type=Path, default=None, help="parameter file (default: params.toml)")
    args = parser.parse_args(argv)
    if min(args.envs) < 1 or args.steps < 1 or args.repeats < 1:
        parser.error("--envs, --steps and --repeats must be positive")
    if args.float64:
        from netcatch.training import precision

        precision.enable_float64()
    try:
        p = params_mod.load(args.params)
    except params_mod.ParamsError as err:
        print(f"netcatch bench sim: error: {err}", file=sys.stderr)
        return 2

    machine = machine_description()
    flops, trans = count_inner_step_ops(p)
    itemsize = 8 if args.float64 else 4
    state_bytes = state_bytes_per_drone(p, itemsize)
    bandwidth = copy_bandwidth_bytes_s()
    print(f"machine: {machine['cpu']}, {machine['cores']} cores, {machine['cpu_mhz']} MHz, "
          f"jax {machine['jax_version']} on {machine['jax_backend']} ({len(machine['devices'])} device(s))")
    print(f"per drone inner step: {flops} FLOPs + {trans} sqrt/sin/cos/exp (jaxpr count); "
          f"state {state_bytes} B per drone, read+written once per 10 ms step")
    peak = machine["peak_f32_flops_estimate"] if machine["jax_backend"] == "cpu" else None
    print(f"roofline inputs: peak {peak / 1e9:.0f} GFLOP/s (estimate), copy bandwidth {bandwidth / 1e9:.1f} GB/s"
          if peak else f"roofline inputs: copy bandwidth {bandwidth / 1e9:.1f} GB/s (host)")
    header = (f"{'envs':>6} {'two-drone steps/s':>18} {'drone inner steps/s':>20} {'GFLOP/s':>8} "
              f"{'% peak':>7} {'GB/s':>6} {'compile s':>9}")
    print(header)
    results = []
    for n in args.envs:
        r = bench_envs(p, n, args.steps, args.repeats, args.float64, args.shard)
        gflops = r["drone_inner_steps_per_s"] * (flops + trans) / 1e9
        gbytes = r["two_drone_steps_per_s"] * 2 * 2 * state_bytes / 1e9
        r.update(gflop_per_s=gflops, state_gbyte_per_s=gbytes,
                 fraction_of_peak=(gflops * 1e9 / peak) if peak else None)
        results.append(r)
        pct = f"{100 * r['fraction_of_peak']:6.1f}%" if peak else "    n/a"
        print(f"{n:>6} {r['two_drone_steps_per_s']:>18,.0f} {r['drone_inner_steps_per_s']:>20,.0f} "
              f"{gflops:>8.1f} {pct:>7} {gbytes:>6.2f} {r['compile_plus_first_call_s']:>9.2f}", flush=True)
    if args.json:
        write_atomic(args.json, json.dumps({"machine": machine, "flops_per_inner_step": flops,
                                            "transcendentals_per_inner_step": trans,
                                            "state_bytes_per_drone": state_bytes,
                                            "copy_bandwidth_bytes_s": bandwidth,
                                            "float64": args.float64, "shard": args.shard,
                                            "results": results}, indent=2) + "\n")
    return 0
