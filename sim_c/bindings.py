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

REPO = Path(__file__).resolve().parents[1]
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
    return lib


def params_fingerprint(float32: bool = False) -> str:
    return load(float32).nc_sim_params_fingerprint().decode()


def rollout(init: np.ndarray, commands: np.ndarray, delay_steps: int | None = None, float32: bool = False,
            inner_steps: int = 10, plant: dict[str, typing.Any] | None = None) -> tuple[np.ndarray, int]:
    """(states (n + 1, 17): initial then after each command held for `inner_steps` 1 ms steps (10: one
    environment step); status 0 or NON_FINITE). `plant` overrides the nominal plant: keys thrust_coeff,
    drag (3), mass, motor_time_constant."""
    lib = load(float32)
    init = np.ascontiguousarray(init, np.float64).reshape(STATE_SIZE)
    commands = np.ascontiguousarray(commands, np.float64).reshape(-1, 4)
    out = np.empty((len(commands) + 1, STATE_SIZE), np.float64)
    ptr = ctypes.POINTER(ctypes.c_double)
    plant_values = None
    if plant is not None:
        plant_values = np.ascontiguousarray([plant["thrust_coeff"], *plant["drag"], plant["mass"],
                                             plant["motor_time_constant"]], np.float64)
    status = lib.nc_sim_rollout_plant(init.ctypes.data_as(ptr), -1 if delay_steps is None else int(delay_steps),
                                      None if plant_values is None else plant_values.ctypes.data_as(ptr),
                                      commands.ctypes.data_as(ptr), len(commands), int(inner_steps),
                                      out.ctypes.data_as(ptr))
    if status == -1:
        raise SimError(f"command delay of {delay_steps} inner steps is outside the delay line, or inner_steps "
                       f"{inner_steps} < 1")
    return out, status
