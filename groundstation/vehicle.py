"""The vehicle process: the C simulator (sim_c, the 1 kHz model with motors, drag, autopilot and command delay)
standing in for the pursuer airframe and its board. Commands in (NC_POLICY_IO, as the flight computer sent them
over the link), true state out (NC_VEHICLE_TRUTH at the mocap rate). Held at its spawn until the supervisor runs
the episode. The board (the flight controller under the rate loop, Betaflight on the paper's quad) flies the
commands in rate mode; it enters its failsafe land mode (sim_c/nc_land.h: level, sink at
flight_controller.descent_speed_m_s on its own estimates) when the flight computer reports FAILSAFE_LAND or when
no command has come for flight_controller.rx_loss_timeout_s (RX loss: the flight computer or its link died),
and it stops the motors when the flight computer says so (motors off, kill) and on touchdown.
`--fc betaflight-sitl`: Betaflight's SITL is the board. The airframe's physics run in lockstep with it in a thread
(betaflight/nc_bf_bridge.c) on Betaflight's motor outputs; the commands reach Betaflight over the radio path
(betaflight/radio.py), so this process takes none, and Betaflight's own failsafe and disarm are the board's.
`--randomise-airframe SEED` flies a plant drawn from the training randomisation ranges (widened by
groundstation.airframe_mismatch_scale) to stand in for a real airframe's mismatch with the model.
"""

from __future__ import annotations

import argparse
import math
import time
import typing
from pathlib import Path

import numpy as np

from netcatch import params as params_mod
from netcatch.groundstation import process
from netcatch.groundstation.betaflight import bridge as bf_bridge
from netcatch.groundstation.supervisor_states import FC_FAILSAFE_LAND, HOLD, KILLED, LAND, RUNNING
from netcatch.sim_c import bindings

# After a hold, land or kill the airframe keeps flying (or falling) on whatever the flight computer commands.
FLYING_STATES = (RUNNING, HOLD, LAND, KILLED)
BOARD_RATE, BOARD_LAND, BOARD_MOTORS_OFF = 0, 1, 2


def randomised_plant(p: params_mod.Params, seed: int) -> dict[str, typing.Any]:
    """A plant drawn once from the randomisation ranges (every factor, whatever its enabled flag)."""
    rng = np.random.default_rng(seed)
    r, widen = p.randomisation, p.groundstation.airframe_mismatch_scale

    def scale(rng_range: typing.Sequence[float], size: int | None = None) -> typing.Any:
        lo, hi = (1.0 + widen * (x - 1.0) for x in rng_range)
        return rng.uniform(lo, hi, size)

    # Scalar scales, so math.exp: libm's exp, as in C; NumPy's SIMD exp misses it by an ulp on some decays.
    values = params_mod.plant_values(p, scale(r.thrust_coeff_scale_range), scale(r.drag_scale_range, 3),
                                     scale(r.mass_scale_range), scale(r.motor_time_constant_scale_range), math)
    return {"thrust_coeff": values.thrust_coeff_n_per_rad_s2, "drag": list(values.drag_coeff_n_s2_per_m2),
            "mass": values.mass_kg, "motor_time_constant": values.motor_time_constant_s,
            "motor_lag_decay": values.motor_lag_decay}


class VehicleProcess(process.Process):
    name = "vehicle"

    def __init__(self, args: argparse.Namespace) -> None:
        super().__init__(args.lcm_url)
        p = params_mod.load(args.params)
        self.tick_hz = p.groundstation.mocap_rate_hz
        self.inner_steps = round(1.0 / (self.tick_hz * p.sim.dt_inner_s))
        if abs(self.inner_steps * p.sim.dt_inner_s * self.tick_hz - 1.0) > 1e-9:
            raise ValueError(f"groundstation.mocap_rate_hz {self.tick_hz} is not a whole number of "
                             f"{p.sim.dt_inner_s} s model steps")
        self.plant = None if args.randomise_airframe is None else randomised_plant(p, args.randomise_airframe)
        flown = p.airframe(args.airframe)
        if args.airframe != "nominal":  # our rate loop as fitted to another board's (params.toml [airframe_*])
            self.plant = {**(self.plant or {}), "rate_gain": list(flown.autopilot.rate_gain_1_s)}
        self.vehicle = bindings.Vehicle([0.0, 0.0, 1.0, 0.0], plant=self.plant, delay_steps=flown.command_delay_steps)
        self.bridge: bf_bridge.Bridge | None = None
        # Through Betaflight the airframe is the world's, above the ground station (process.realtime_priority): the
        # bridge's thread keeps Betaflight's 1 kHz loop, as a physical airframe would whatever the ground's load
        self.world = args.fc == "betaflight-sitl"
        if args.fc == "betaflight-sitl":
            # Not before the SITL is configured and started for good: a SITL that gets state packets while it
            # starts can crash (seen: SIGSEGV at start), and configuring it starts it three times.
            deadline = time.monotonic() + 60.0
            while args.wait_for and not Path(args.wait_for).exists():
                if time.monotonic() > deadline:
                    raise ValueError(f"{args.wait_for} did not appear in 60 s")
                time.sleep(0.1)
            b = p.betaflight
            self.bridge = bf_bridge.Bridge([0.0, 0.0, 1.0, 0.0], b.bridge_reply_timeout_s, b.bridge_max_behind_s,
                                           plant=None if self.plant is None else bindings.plant_values(self.plant))
            self.bridge.start()
        self.flight_bridge_start: dict[str, int] | None = None
        self.bridge_episodes: list[dict[str, int]] = []  # the bridge's figures over each episode's flight
        self.hover = p.sim.gravity_m_s2
        self.command = np.array([self.hover, 0.0, 0.0, 0.0])
        self.command_input_utime = self.command_received_utime = 0
        self.rx_loss_timeout_s = p.flight_controller.rx_loss_timeout_s
        self.last_command_s: float | None = None
        self.board_mode, self.board_reason = BOARD_RATE, ""
        self.land_entries = 0
        self.episode, self.pinned, self.failed = -1, True, False
        self.commands_applied = 0
        self.detail = "waiting for an episode" + ("" if self.plant is None else f" (randomised plant {self.plant})")
        self.on("NC_EPISODE", self.on_episode)
        self.on("NC_SUPERVISOR_STATE", self.on_supervisor)
        self.on("NC_POLICY_IO", self.on_command)

    def on_episode(self, msg: typing.Any) -> None:
        spawn = np.asarray(msg.pursuer_spawn, np.float64)
        if not np.all(np.isfinite(spawn)):
            raise ValueError(f"non-finite spawn {spawn}")
        if msg.episode == self.episode:
            return
        self.vehicle.reset(spawn)
        if self.bridge is not None:
            self.bridge.reset(spawn)
        self.episode, self.pinned, self.failed = msg.episode, True, False
        self.command = np.array([self.hover, 0.0, 0.0, 0.0])
        self.board_mode, self.board_reason, self.last_command_s = BOARD_RATE, "", None
        self.detail = f"episode {msg.episode}: at the spawn"

    def on_supervisor(self, msg: typing.Any) -> None:
        if msg.episode != self.episode:
            return
        if msg.state == RUNNING and self.pinned and self.board_mode == BOARD_RATE:
            self.pinned = False
            if self.bridge is not None:
                self.bridge.fly()
                self.flight_bridge_start = self.bridge_counts(self.bridge)
            self.last_command_s = time.monotonic()  # RX loss counts from the start of the flight
            self.detail = f"episode {self.episode}: flying"
        elif not self.pinned and msg.state not in FLYING_STATES:
            self.pinned = True
            if self.bridge is not None:
                self.bridge.hold()
                self.end_bridge_flight(self.bridge)
            self.detail = f"episode {self.episode}: ended, holding"

    def on_command(self, msg: typing.Any) -> None:
        command = np.asarray(msg.command, np.float64) if msg.motors_enabled else np.zeros(4)
        if not np.all(np.isfinite(command)):
            raise ValueError("non-finite command")  # counted and dropped: NaN never reaches the motors
        self.command = command
        self.command_input_utime, self.command_received_utime = msg.input_utime, process.utime_now()
        self.commands_applied += 1
        self.last_command_s = time.monotonic()
        # Held at the spawn (before a flight or after it) the board's mode is not latched: a flight computer that
        # failed safe while the episode was arming, and was armed again, must not leave the next flight in land mode
        if self.pinned:
            return
        if not msg.motors_enabled:
            self.set_board(BOARD_MOTORS_OFF, f"flight computer mode {msg.mode}: motors off")
        elif msg.mode == FC_FAILSAFE_LAND:
            self.set_board(BOARD_LAND, "flight computer FAILSAFE_LAND")

    def set_board(self, mode: int, reason: str) -> None:
        """Land mode and motors off are latched until the next episode: the board never returns to rate mode in
        the air, and stopped motors stay stopped."""
        if mode <= self.board_mode:
            return
        self.board_mode, self.board_reason = mode, reason
        self.land_entries += mode == BOARD_LAND
        self.detail = f"episode {self.episode}: board {('rate', 'land', 'motors off')[mode]} ({reason})"

    @staticmethod
    def bridge_counts(bridge: bf_bridge.Bridge) -> dict[str, int]:
        bridge.read()
        st = bridge.stats
        return {"steps": st.steps, "late_steps": st.late_steps, "missed_replies": st.missed_replies,
                "late_wakeups_5ms": st.late_bins[len(bf_bridge.LATE_BIN_EDGES_MS) - 1]
                + st.late_bins[len(bf_bridge.LATE_BIN_EDGES_MS)]}  # wake-ups 5 ms late or more

    def end_bridge_flight(self, bridge: bf_bridge.Bridge) -> None:
        """The bridge's figures over the flight that ends (the share of late steps per episode, beside its
        outcome in the analysis)."""
        if self.flight_bridge_start is None:
            return
        now = self.bridge_counts(bridge)
        self.bridge_episodes.append({"episode": self.episode,
                                     **{k: now[k] - self.flight_bridge_start[k] for k in now}})
        self.flight_bridge_start = None

    def tick_betaflight(self, bridge: bf_bridge.Bridge) -> None:
        """Betaflight flies the airframe in the bridge's thread: here its state is read, and held on the floor."""
        bridge.read()  # its counters
        # The airframe as it was at this tick's scheduled time (the truth is stamped with it): a tick run late on a
        # loaded machine would otherwise publish a state the model reached later
        state, _ = bridge.read_at(self.tick_due_s)
        if bridge.stats.non_finite and not self.failed:
            self.failed, self.health = True, process.HEALTH_FAILED
            self.detail = f"episode {self.episode}: the model state became non-finite"
        elif not self.pinned and state[2] < 0.0:
            bridge.hold()
            self.end_bridge_flight(bridge)
            self.pinned = True
            self.detail = f"episode {self.episode}: on the ground"
        self.vehicle.load(state)

    def tick(self, now_s: float) -> None:
        if self.bridge is not None:
            self.tick_betaflight(self.bridge)
        elif not self.pinned and not self.failed:
            if self.last_command_s is not None and time.monotonic() - self.last_command_s > self.rx_loss_timeout_s:
                self.set_board(BOARD_LAND, "RX loss")
            if self.board_mode == BOARD_LAND:
                status = self.vehicle.step_land(self.inner_steps)
            else:
                status = self.vehicle.step(self.command if self.board_mode == BOARD_RATE else np.zeros(4),
                                           self.inner_steps)
            if status != 0:
                self.failed, self.health = True, process.HEALTH_FAILED
                self.detail = f"episode {self.episode}: the model state became non-finite"
            elif self.vehicle.state[2] < 0.0:  # on the floor: it stays there until the next episode
                self.pinned = True
                if self.board_mode == BOARD_LAND:  # the board's land detection stops the motors
                    self.board_mode, self.board_reason = BOARD_MOTORS_OFF, "landed"
                self.detail = f"episode {self.episode}: on the ground"
        if self.failed:
            return
        truth = self.message("NC_VEHICLE_TRUTH")
        # Stamped with the tick's scheduled time, the moment the model's state stands for (each tick advances it by
        # one period whenever it runs): a tick run late on a loaded machine must not look like a position jump.
        truth.utime -= max(0, round((time.monotonic() - self.tick_due_s) * 1e6))
        s = self.vehicle.state
        truth.episode, truth.pinned = self.episode, self.pinned
        truth.position_m, truth.velocity_m_s = list(s[0:3]), list(s[3:6])
        truth.quaternion_wxyz, truth.body_rate_rad_s, truth.motor_speed_rad_s = list(s[6:10]), list(s[10:13]), \
            list(s[13:17])
        truth.applied_command = list(self.command)
        truth.command_input_utime, truth.command_received_utime = self.command_input_utime, \
            self.command_received_utime
        truth.board_mode, truth.board_reason = self.board_mode, self.board_reason
        self.publish("NC_VEHICLE_TRUTH", truth)

    def stats(self) -> dict[str, typing.Any]:
        out = {"commands_applied": self.commands_applied, "land_mode_entries": self.land_entries, "plant": self.plant}
        if self.bridge is not None:
            self.bridge.read()
            out["betaflight_bridge"] = self.bridge.stats.as_dict()
            out["betaflight_bridge_episodes"] = self.bridge_episodes
            self.bridge.close()
        return out


def main(argv: list[str] | None = None) -> int:
    parser = process.base_parser(__doc__.splitlines()[0])
    parser.add_argument("--fc", default="model", choices=("model", "betaflight-sitl"),
                        help="the board: our model's rate autopilot (default) or Betaflight's SITL")
    parser.add_argument("--wait-for", default=None, help="with --fc betaflight-sitl: start the bridge once this file "
                                                         "exists (the SITL's configuration)")
    parser.add_argument("--airframe", choices=params_mod.AIRFRAMES, default="nominal",
                        help="our model's rate loop: params.toml's (nominal) or one fitted to a board's")
    parser.add_argument("--randomise-airframe", type=int, default=None, metavar="SEED",
                        help="fly a plant drawn from the randomisation ranges with this seed")
    return process.main_of(VehicleProcess, parser, argv)


if __name__ == "__main__":
    raise SystemExit(main())
