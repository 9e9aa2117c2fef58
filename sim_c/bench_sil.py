"""`netcatch bench sil`: wall time of a 10 s episode (two drones, 1 kHz physics, the policy at 100 Hz):
the C SIL (firmware float policy in the loop, one thread) against the JAX engine with one environment
and batched, on this machine. Reported per 1000 environment steps (= one full-length episode), from
whole episodes of the exported pursuer against APF."""

from __future__ import annotations

import argparse
import ctypes
import os
import time

import numpy as np

from netcatch import layout
from netcatch import params as params_mod
from netcatch.machine import cpu_name
from netcatch.sim_c import sil


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="netcatch bench sil", description=__doc__.split("\n\n")[0])
    parser.add_argument("--episodes", type=int, default=200)
    args = parser.parse_args(argv)
    from netcatch import policy_specs
    from netcatch.training import evaluate

    p = params_mod.load(None)
    export = layout.export_dir("float")
    if not (export / "nc_model.h").exists():
        print("netcatch bench sil: error: no build/export/float (run make firmware)")
        return 2
    sil.run(p, "small", str(export), "apf", 2, seed=0)  # build and warm up
    lib = sil.library(export)
    starts = sil.spawns(p, "small", args.episodes, 0)
    steps, total_steps = ctypes.c_int(), 0
    dbl = ctypes.POINTER(ctypes.c_double)
    t0 = time.perf_counter()
    for i in range(args.episodes):
        spawn = np.ascontiguousarray(starts[i].reshape(8))
        lib.nc_sil_episode(0, sil.FIRMWARE_KIND, sil.KINDS["apf"], spawn.ctypes.data_as(dbl), -1, None,
                           ctypes.byref(steps))
        total_steps += steps.value
    c_per_1000 = (time.perf_counter() - t0) / total_steps * 1000

    pursuer = policy_specs.load_policy(str(export), "pursuer", p, "small")
    evader = policy_specs.load_policy("apf", "evader", p, "small")
    jax_rows = {}
    for label, episodes, chunk in (("JAX, 1 environment", 20, 1), ("JAX, 1000 environments", 1000, 1000)):
        evaluate.run_episodes(p, "small", pursuer, evader, chunk, 0, chunk)  # compile
        t0 = time.perf_counter()
        _, lengths = evaluate.run_episodes(p, "small", pursuer, evader, episodes, 0, chunk)
        jax_rows[label] = (time.perf_counter() - t0) / int(lengths.sum()) * 1000
    episode_s = p.task.episode_s
    print(f"machine: {cpu_name()}, {os.cpu_count()} cores")
    print(f"{'engine':34s}{'10 s episode (ms)':>20s}{'x real time':>14s}")
    print(f"{'C SIL, firmware policy, 1 thread':34s}{c_per_1000 * 1e3:20.2f}{episode_s / c_per_1000:14.0f}")
    for label, per in jax_rows.items():
        note = " (amortised)" if "1000" in label else ""
        print(f"{label + note:34s}{per * 1e3:20.2f}{episode_s / per:14.0f}")
    print(f"({args.episodes} C episodes, {total_steps:,} steps; an episode's time is per 1000 environment steps)")
    return 0
