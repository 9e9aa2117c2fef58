"""ctypes bindings of the C simulator (sim_c/), used by `netcatch sim rollout --engine c`, the tests and the
ground station's vehicle process. The shared libraries are built by `make sim_c` (build/sim_c/).

NETCATCH_SIM_LIBRARY overrides the library path (the tests point it at the ASan/UBSan build).
"""

from __future__ import annotations

import ctypes
import functools
import os
import subprocess
import typing
from pathlib import Path

import numpy as np

from netcatch.layout import REPO

BUILD = REPO / "build" / "sim_c"
STATE_SIZE = 17
NON_FINITE = -2


class SimError(RuntimeError):
    """The C simulator refused an input or could not be loaded; the message says which."""


def library_path(float32: bool = False) -> Path:
    override = os.environ.get("NETCATCH_SIM_LIBRARY")
    if override and not float32:
        return Path(override)
    return BUILD / ("libnc_sim_f32.so" if float32 else "libnc_sim.so")


def build() -> None:
    out = subprocess.run(["make", "-s", "sim_c"], cwd=REPO, capture_output=True, text=True, timeout=600)
    if out.returncode != 0:
        raise SimError(f"make sim_c failed:\n{out.stdout}{out.stderr}")


@functools.cache
def load(float32: bool = False) -> ctypes.CDLL:
    path = library_path(float32)
    if not path.exists():
        build()
    lib = ctypes.CDLL(str(path))
    double_p = ctypes.POINTER(ctypes.c_double)
    lib.nc_sim_rollout.argtypes = [double_p, ctypes.c_int, double_p, ctypes.c_int, ctypes.c_int, double_p]
    lib.nc_sim_rollout.restype = ctypes.c_int
    lib.nc_sim_rollout_plant.argtypes = [double_p, ctypes.c_int, double_p, double_p, ctypes.c_int, ctypes.c_int,
                                         double_p]
    lib.nc_sim_rollout_plant.restype = ctypes.c_int
    lib.nc_sim_params_fingerprint.restype = ctypes.c_char_p
    lib.nc_sim_is_float32.restype = ctypes.c_int
    lib.nc_sim_vehicle_bytes.restype = ctypes.c_int
    lib.nc_sim_vehicle_reset.argtypes = [ctypes.c_void_p, double_p, ctypes.c_int, double_p]
    lib.nc_sim_vehicle_reset.restype = ctypes.c_int
    lib.nc_sim_nominal_plant.argtypes = [double_p]
    lib.nc_sim_nominal_plant.restype = None
    lib.nc_sim_vehicle_step.argtypes = [ctypes.c_void_p, double_p, ctypes.c_int, double_p]
    lib.nc_sim_vehicle_step.restype = ctypes.c_int
    lib.nc_sim_vehicle_load.argtypes = [ctypes.c_void_p, double_p]
    lib.nc_sim_vehicle_load.restype = ctypes.c_int
    lib.nc_sim_vehicle_step_land.argtypes = [ctypes.c_void_p, ctypes.c_int, double_p]
    lib.nc_sim_vehicle_step_land.restype = ctypes.c_int
    lib.nc_sim_land_command.argtypes = [double_p, double_p]
    lib.nc_sim_land_command.restype = None
    lib.nc_sim_judge.argtypes = [ctypes.c_int, double_p, double_p, ctypes.c_int, double_p]
    lib.nc_sim_judge.restype = ctypes.c_int
    return lib


def params_fingerprint(float32: bool = False) -> str:
    return load(float32).nc_sim_params_fingerprint().decode()


PLANT_SIZE = 10


def nominal_plant() -> dict[str, typing.Any]:
    """The nominal airframe as the C simulator holds it (keys of `plant_values`)."""
    out = np.zeros(PLANT_SIZE)
    load().nc_sim_nominal_plant(out.ctypes.data_as(ctypes.POINTER(ctypes.c_double)))
    return {"thrust_coeff": out[0], "drag": out[1:4].tolist(), "mass": out[4], "motor_time_constant": out[5],
            "motor_lag_decay": out[6], "rate_gain": out[7:10].tolist()}


def plant_values(plant: dict[str, typing.Any] | None) -> np.ndarray | None:
    """A plant (keys thrust_coeff, drag (3), mass, motor_time_constant, motor_lag_decay, rate_gain (3): the board's
    rate loop; a key left out is the nominal airframe's) as the C API's PLANT_SIZE values. The motor time constant
    and its decay exp(-dt / tau) come as a pair (netcatch.params.plant_values forms both): one alone must be the
    nominal one, else the pair would not match."""
    if plant is None:
        return None
    unknown = set(plant) - {"thrust_coeff", "drag", "mass", "motor_time_constant", "motor_lag_decay", "rate_gain"}
    if unknown:
        raise SimError(f"unknown plant keys {sorted(unknown)}")
    nominal = nominal_plant()
    lag = [key for key in ("motor_time_constant", "motor_lag_decay") if key in plant]
    if len(lag) == 1 and plant[lag[0]] != nominal[lag[0]]:
        raise SimError(f"plant {lag[0]} {plant[lag[0]]} is not the nominal one, and its pair (motor_time_constant, "
                       "motor_lag_decay) is not given: take both from netcatch.params.plant_values")
    full = {**nominal, **plant}
    return np.ascontiguousarray([full["thrust_coeff"], *full["drag"], full["mass"], full["motor_time_constant"],
                                 full["motor_lag_decay"], *full["rate_gain"]], np.float64)


class Vehicle:
    """One airframe stepped in real time (the ground station's vehicle and evader): its own delay line and motor
    state carried from step to step, unlike `rollout`, which starts from hover commands every call."""

    def __init__(self, spawn: typing.Sequence[float], plant: dict[str, typing.Any] | None = None,
                 delay_steps: int | None = None, float32: bool = False) -> None:
        self._lib = load(float32)
        self._memory = ctypes.create_string_buffer(self._lib.nc_sim_vehicle_bytes())
        self._plant = plant_values(plant)
        self._delay = -1 if delay_steps is None else int(delay_steps)
        self.state = np.zeros(STATE_SIZE, np.float64)
        self.reset(spawn)

    def reset(self, spawn: typing.Sequence[float]) -> None:
        """Level hover at spawn [x, y, z, yaw], delay line full of the hover command."""
        ptr = ctypes.POINTER(ctypes.c_double)
        spawn_values = np.ascontiguousarray(spawn, np.float64).reshape(4)
        status = self._lib.nc_sim_vehicle_reset(self._memory, spawn_values.ctypes.data_as(ptr), self._delay,
                                                None if self._plant is None else self._plant.ctypes.data_as(ptr))
        if status != 0:
            raise SimError(f"vehicle reset refused: delay {self._delay} or plant {self._plant} out of range")
        zero = np.zeros(4)
        self._lib.nc_sim_vehicle_step(self._memory, zero.ctypes.data_as(ptr), 0, self.state.ctypes.data_as(ptr))

    def step(self, command: typing.Sequence[float], inner_steps: int) -> int:
        """Advance inner_steps 1 ms steps with `command` issued at each; self.state holds the result. Returns 0, or
        NON_FINITE once the state is no longer finite."""
        ptr = ctypes.POINTER(ctypes.c_double)
        cmd = np.ascontiguousarray(command, np.float64).reshape(4)
        return self._lib.nc_sim_vehicle_step(self._memory, cmd.ctypes.data_as(ptr), int(inner_steps),
                                             self.state.ctypes.data_as(ptr))

    def load(self, state: typing.Sequence[float]) -> None:
        """Set p, v, q, w and the motor speeds (17 values); the plant and the delay line are kept."""
        ptr = ctypes.POINTER(ctypes.c_double)
        values = np.ascontiguousarray(state, np.float64).reshape(STATE_SIZE)
        if self._lib.nc_sim_vehicle_load(self._memory, values.ctypes.data_as(ptr)) != 0:
            raise SimError(f"vehicle state {values} is not finite")
        self.state[:] = values

    def step_land(self, inner_steps: int) -> int:
        """Advance inner_steps 1 ms steps in the board's failsafe land mode (sim_c/nc_land.h: level, then sink at
        flight_controller.descent_speed_m_s on its own estimates); returns as `step`."""
        ptr = ctypes.POINTER(ctypes.c_double)
        return self._lib.nc_sim_vehicle_step_land(self._memory, int(inner_steps), self.state.ctypes.data_as(ptr))


def land_command(state: typing.Sequence[float]) -> np.ndarray:
    """The board's failsafe land-mode command [c, wx, wy, wz] (sim_c/nc_land.h) for a state of 17 values."""
    ptr = ctypes.POINTER(ctypes.c_double)
    values = np.ascontiguousarray(state, np.float64).reshape(STATE_SIZE)
    out = np.zeros(4)
    load().nc_sim_land_command(values.ctypes.data_as(ptr), out.ctypes.data_as(ptr))
    return out


def judge(large_arena: bool, before: np.ndarray, after: np.ndarray, step_count: int = 0) -> tuple[int, float]:
    """The task's done reason (task.DONE_REASONS index) of a move between two (pursuer, evader) pairs of 17-value
    states, and the swept net distance; step_count steps taken so far (a timeout at the episode length)."""
    ptr = ctypes.POINTER(ctypes.c_double)
    b = np.ascontiguousarray(before, np.float64).reshape(2 * STATE_SIZE)
    a = np.ascontiguousarray(after, np.float64).reshape(2 * STATE_SIZE)
    distance = ctypes.c_double()
    reason = load().nc_sim_judge(int(large_arena), b.ctypes.data_as(ptr), a.ctypes.data_as(ptr), int(step_count),
                                 ctypes.byref(distance))
    return reason, distance.value


def rollout(init: np.ndarray, commands: np.ndarray, delay_steps: int | None = None, float32: bool = False,
            inner_steps: int = 10, plant: dict[str, typing.Any] | None = None) -> tuple[np.ndarray, int]:
    """(states (n + 1, 17): initial then after each command held for `inner_steps` 1 ms steps (10: one
    environment step); status 0 or NON_FINITE). `plant` overrides the nominal plant (keys of `plant_values`)."""
    lib = load(float32)
    init = np.ascontiguousarray(init, np.float64).reshape(STATE_SIZE)
    commands = np.ascontiguousarray(commands, np.float64).reshape(-1, 4)
    out = np.empty((len(commands) + 1, STATE_SIZE), np.float64)
    ptr = ctypes.POINTER(ctypes.c_double)
    given = plant_values(plant)
    status = lib.nc_sim_rollout_plant(init.ctypes.data_as(ptr), -1 if delay_steps is None else int(delay_steps),
                                      None if given is None else given.ctypes.data_as(ptr),
                                      commands.ctypes.data_as(ptr), len(commands), int(inner_steps),
                                      out.ctypes.data_as(ptr))
    if status == -1:
        raise SimError(f"command delay of {delay_steps} inner steps is outside the delay line, or inner_steps "
                       f"{inner_steps} < 1")
    return out, status
