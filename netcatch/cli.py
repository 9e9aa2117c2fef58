"""The `netcatch` command: one entry point, subcommands implemented next to what they run."""

from __future__ import annotations

import sys

USAGE = """usage: netcatch COMMAND [ARGS]   (netcatch COMMAND --help for each)

commands:
  sim rollout   run the flight model through a command sequence (INIT.json, CMDS.csv -> TRAJ.csv)
  sim rmse      next-state prediction error of a flight log (sim-to-real analysis)
  bench sim     two-drone simulator throughput at 1, 64, 1024 and 8192 environments
  bench policy  policy latency: float and int8 C vs onnxruntime on the host; Cortex-M4F estimate
  bench sil     a 10 s episode: C SIL (firmware in the loop) vs the JAX engine
  bench train   PPO environment steps/s per configuration, against the measured matmul roof
  bench gs      ground-station latency (mocap -> command), 100 Hz jitter and CPU per process
  train         competitive PPO of the pursuer and the evader (configs paper, cpu, smoke)
  population    a population game: best responses to Nash mixtures of both sides (PSRO)
  exploit       how beatable a pursuer or evader is: a best response trained against it
  pair          one checkpoint of the pursuer of one run and the evader of another (to ship a pair)
  plot          learning curves of a training run, or a population's matrix and mixtures (PNG)
  diagnose      split-half policy-gradient cosines at a checkpoint: signal or noise
  diagnose step a run's change of a policy against its reverse and random changes of its size: uphill or not
  eval          seeded episodes of a pursuer against an evader, with the paper's metrics
  table         every pairing in one or both arenas, in the seed paper's layout, beside its numbers
  demo          SE(3) controller flying the model through waypoints, printing tracking error
  sil           episodes of the exported firmware policy in the loop with the C simulator
  export        a checkpoint's actor as C (float32 or integer-only int8), with self-test vectors
  params        check params.toml; generate the C header or docs/parameters.md
  gs run        a headless lab session: LCM processes, firmware over CAN, log, summary, PNGs
  gs analyse    the summary, report, RMSE and PNGs of a session log
  gs replay     a session's recorded firmware inputs through a policy again: command differences
"""


def main(argv: list[str] | None = None) -> int:
    # The dispatcher: each subcommand's module is imported only when that command runs, so `netcatch --help` loads
    # nothing beyond this module (no JAX) and a command only what it uses. tests/test_imports.py exempts this module
    # from its rule that a function-local import adds a heavy package its module's top-level imports do not load.
    args = list(sys.argv[1:] if argv is None else argv)
    if not args or args[0] in ("-h", "--help", "help"):
        print(USAGE, end="")
        return 0 if args else 2
    command, rest = args[0], args[1:]
    if command == "sim" and rest[:1] == ["rollout"]:
        from netcatch.training import rollout

        return rollout.main(rest[1:])
    if command == "sim" and rest[:1] == ["rmse"]:
        from netcatch.sim_c import rmse

        return rmse.main(rest[1:])
    if command == "bench" and rest[:1] == ["sim"]:
        from netcatch.training import bench_sim

        return bench_sim.main(rest[1:])
    if command == "train":
        from netcatch.training import train

        return train.main(rest)
    if command == "population":
        from netcatch.training import population

        return population.main(rest)
    if command == "exploit":
        from netcatch.training import exploit

        return exploit.main(rest)
    if command == "pair":
        from netcatch.training import pair

        return pair.main(rest)
    if command == "diagnose" and rest[:1] == ["step"]:
        from netcatch.training import step_probe

        return step_probe.main(rest[1:])
    if command == "diagnose":
        from netcatch.training import diagnose

        return diagnose.main(rest)
    if command == "plot":
        from netcatch.training import plot_run

        return plot_run.main(rest)
    if command == "eval":
        from netcatch import policy_specs
        from netcatch.training import evaluate

        return evaluate.main(rest, policy_specs.load_policy)
    if command == "table":
        from netcatch import policy_specs
        from netcatch.training import table

        return table.main(rest, policy_specs.load_policy)
    if command == "bench" and rest[:1] == ["sil"]:
        from netcatch.sim_c import bench_sil

        return bench_sil.main(rest[1:])
    if command == "bench" and rest[:1] == ["gs"]:
        from netcatch.groundstation import bench_gs

        return bench_gs.main(rest[1:])
    if command == "bench" and rest[:1] == ["policy"]:
        from netcatch.export import bench_policy

        return bench_policy.main(rest[1:])
    if command == "bench" and rest[:1] == ["train"]:
        from netcatch.training import bench_train

        return bench_train.main(rest[1:])
    if command == "demo":
        from netcatch.training import demo

        return demo.main(rest)
    if command == "sil":
        from netcatch.sim_c import sil

        return sil.main(rest)
    if command == "export":
        from netcatch.export import exporter

        return exporter.main(rest)
    if command == "gs" and rest[:1] == ["run"]:
        from netcatch.groundstation import session

        return session.main(rest[1:])
    if command == "gs" and rest[:1] == ["analyse"]:
        from netcatch.groundstation import analyse

        return analyse.main(rest[1:])
    if command == "gs" and rest[:1] == ["replay"]:
        from netcatch.groundstation import replay

        return replay.main(rest[1:])
    if command == "params":
        from netcatch import codegen

        return codegen.main(rest)
    print(f"netcatch: unknown command {' '.join(args[:2])!r}\n\n{USAGE}", file=sys.stderr, end="")
    return 2


if __name__ == "__main__":
    sys.exit(main())
