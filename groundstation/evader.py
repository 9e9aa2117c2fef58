"""The evader process: the simulated target, with its own airframe (sim_c model) and policy — a heuristic
(hover, apf) or the learned evader (an export folder: `netcatch export --role evader`, its C kernel built into
the SIL library) — at 100 Hz. It observes the pursuer through the ground station's state estimate
(NC_ESTIMATE), as the flight computer does, and publishes its true state (NC_EVADER). Held at its spawn until
the supervisor runs the episode.
"""

from __future__ import annotations

import argparse
import ctypes
import json
import typing
from pathlib import Path

import numpy as np

from netcatch import params as params_mod
from netcatch.groundstation import process
from netcatch.groundstation.supervisor_states import RUNNING
from netcatch.sim_c import bindings, sil


class EvaderProcess(process.Process):
    name = "evader"

    def __init__(self, args: argparse.Namespace) -> None:
        super().__init__(args.lcm_url)
        p = params_mod.load(args.params)
        self.large = args.arena == "large"
        self.tick_hz = 1.0 / p.dt_env_s
        self.inner_steps = p.sim.inner_steps_per_env_step
        if args.evader in ("hover", "apf"):
            self.kind, self.policy_name = sil.KINDS[args.evader], args.evader
            self.lib = sil.library(None)
        else:
            directory = Path(args.evader)
            try:
                sil.check_export(directory, "evader", args.arena)
            except sil.SilError as exc:
                raise ValueError(str(exc)) from exc
            self.kind = sil.EXPORTED_EVADER_KIND
            self.policy_name = json.loads((directory / "model.json").read_text())["fingerprint"]
            self.lib = sil.library(None, directory)
        dbl = ctypes.POINTER(ctypes.c_double)
        self.lib.nc_sil_evader_command.argtypes = [ctypes.c_int, ctypes.c_int, dbl, dbl, dbl, dbl]
        self.lib.nc_sil_evader_command.restype = ctypes.c_int
        self.vehicle = bindings.Vehicle([0.0, 0.0, 1.0, 0.0])
        self.spawn = np.zeros(4)
        self.pursuer = np.zeros(bindings.STATE_SIZE)
        self.pursuer[6] = 1.0
        self.command = np.zeros(4)
        self.episode, self.pinned, self.failed = -1, True, False
        self.detail = f"{self.policy_name}: waiting for an episode"
        self.on("NC_EPISODE", self.on_episode)
        self.on("NC_SUPERVISOR_STATE", self.on_supervisor)
        self.on("NC_ESTIMATE", self.on_estimate)

    def on_episode(self, msg: typing.Any) -> None:
        spawn = np.asarray(msg.evader_spawn, np.float64)
        if not np.all(np.isfinite(spawn)):
            raise ValueError(f"non-finite spawn {spawn}")
        if msg.episode == self.episode:
            return
        self.vehicle.reset(spawn)
        self.spawn = np.ascontiguousarray(spawn)
        self.pursuer[0:3] = msg.pursuer_spawn[0:3]
        self.episode, self.pinned, self.failed = msg.episode, True, False
        self.detail = f"{self.policy_name}: episode {msg.episode} at the spawn"

    def on_supervisor(self, msg: typing.Any) -> None:
        if msg.episode != self.episode:
            return
        running = msg.state == RUNNING
        if running == self.pinned:
            self.pinned = not running
            self.detail = f"{self.policy_name}: episode {self.episode} " + ("flying" if running else "holding")

    def on_estimate(self, msg: typing.Any) -> None:
        values = np.concatenate([msg.position_m, msg.velocity_m_s, msg.quaternion_wxyz, msg.body_rate_rad_s])
        if not np.all(np.isfinite(values)):
            raise ValueError("non-finite estimate")
        if msg.valid:
            self.pursuer[:13] = values

    def tick(self, now_s: float) -> None:
        if not self.pinned and not self.failed:
            dbl = ctypes.POINTER(ctypes.c_double)
            state = np.ascontiguousarray(self.vehicle.state)
            self.lib.nc_sil_evader_command(int(self.large), self.kind, state.ctypes.data_as(dbl),
                                           self.pursuer.ctypes.data_as(dbl), self.spawn.ctypes.data_as(dbl),
                                           self.command.ctypes.data_as(dbl))
            if self.vehicle.step(self.command, self.inner_steps) != 0:
                self.failed, self.health = True, process.HEALTH_FAILED
                self.detail = f"episode {self.episode}: the evader's state became non-finite"
        if self.failed:
            return
        out = self.message("NC_EVADER")
        s = self.vehicle.state
        out.policy = self.policy_name
        out.position_m, out.velocity_m_s = list(s[0:3]), list(s[3:6])
        out.quaternion_wxyz, out.body_rate_rad_s = list(s[6:10]), list(s[10:13])
        self.publish("NC_EVADER", out)


def main(argv: list[str] | None = None) -> int:
    parser = process.base_parser(__doc__.splitlines()[0])
    parser.add_argument("--evader", default="apf", help="hover, apf or an evader export folder (default: apf)")
    parser.add_argument("--arena", default="small", choices=("small", "large"))
    return process.main_of(EvaderProcess, parser, argv)


if __name__ == "__main__":
    raise SystemExit(main())
