"""ctypes binding of libnc_bf_bridge (nc_bf_bridge.h): the pursuer airframe's physics in lockstep with Betaflight's
SITL, in a thread of its own. Built by `make groundstation` (build/groundstation/); NETCATCH_BF_BRIDGE_LIBRARY
overrides the path (the tests point it at the ASan/UBSan build)."""

from __future__ import annotations

import ctypes
import functools
import math
import os
import typing
from pathlib import Path

import numpy as np

from netcatch.layout import REPO
from netcatch.sim_c import bindings

LIBRARY = REPO / "build" / "groundstation" / "libnc_bf_bridge.so"
STATE_PORT, MOTOR_PORT = 9003, 9002  # Betaflight's SITL: it listens for the state on 9003, sends motors to 9002
LATE_BIN_EDGES_MS = (0.1, 0.5, 1.0, 2.0, 5.0, 10.0)


class BridgeError(RuntimeError):
    pass


def speed_full_rad_s(p: typing.Any) -> float:
    """The motor speed at Betaflight's full output: the rotor's full thrust (as nc_bf_bridge.c computes it)."""
    return math.sqrt(p.motor.thrust_max_per_rotor_n / p.vehicle.thrust_coeff_n_per_rad_s2)


class Stats(ctypes.Structure):
    _fields_ = [("steps", ctypes.c_ulonglong), ("exchanges", ctypes.c_ulonglong), ("late_steps", ctypes.c_ulonglong),
                ("late_bins", ctypes.c_ulonglong * (len(LATE_BIN_EDGES_MS) + 1)),
                ("missed_replies", ctypes.c_ulonglong), ("bad_replies", ctypes.c_ulonglong),
                ("stale_replies", ctypes.c_ulonglong), ("resyncs", ctypes.c_ulonglong),
                ("max_late_s", ctypes.c_double), ("reply_latency_sum_s", ctypes.c_double),
                ("reply_latency_max_s", ctypes.c_double), ("sim_time_s", ctypes.c_double),
                ("flying", ctypes.c_int), ("non_finite", ctypes.c_int)]

    def as_dict(self) -> dict[str, typing.Any]:
        replied = max(1, self.exchanges - self.missed_replies)
        return {"steps": self.steps, "exchanges": self.exchanges, "late_steps": self.late_steps,
                "late_share": self.late_steps / max(1, self.steps),
                "lateness_ms_histogram": dict(zip([f"<{e}" for e in LATE_BIN_EDGES_MS] + [f">={LATE_BIN_EDGES_MS[-1]}"],
                                                  list(self.late_bins), strict=True)),
                "missed_replies": self.missed_replies, "bad_replies": self.bad_replies,
                "stale_replies": self.stale_replies, "resyncs": self.resyncs,
                "max_late_ms": round(self.max_late_s * 1e3, 3),
                "reply_latency_mean_ms": round(self.reply_latency_sum_s / replied * 1e3, 4),
                "reply_latency_max_ms": round(self.reply_latency_max_s * 1e3, 3),
                "sim_time_s": round(self.sim_time_s, 3), "non_finite": bool(self.non_finite)}


_double_p = ctypes.POINTER(ctypes.c_double)


@functools.cache
def load() -> ctypes.CDLL:
    path = Path(os.environ.get("NETCATCH_BF_BRIDGE_LIBRARY", LIBRARY))
    if not path.exists():
        raise BridgeError(f"{path} is missing: `make groundstation` builds it")
    lib = ctypes.CDLL(str(path))
    lib.nc_bf_bridge_open.argtypes = [ctypes.c_char_p, ctypes.c_int, ctypes.c_int, ctypes.c_double, ctypes.c_double,
                                      _double_p, _double_p, ctypes.c_char_p, ctypes.c_int]
    lib.nc_bf_bridge_open.restype = ctypes.c_void_p
    lib.nc_bf_bridge_start.argtypes = [ctypes.c_void_p]
    lib.nc_bf_bridge_reset.argtypes = [ctypes.c_void_p, _double_p]
    lib.nc_bf_bridge_hold_state.argtypes = [ctypes.c_void_p, _double_p]
    lib.nc_bf_bridge_hold.argtypes = [ctypes.c_void_p]
    lib.nc_bf_bridge_fly.argtypes = [ctypes.c_void_p]
    lib.nc_bf_bridge_read.argtypes = [ctypes.c_void_p, _double_p, _double_p, ctypes.POINTER(Stats)]
    lib.nc_bf_bridge_read_at.argtypes = [ctypes.c_void_p, ctypes.c_double, _double_p]
    lib.nc_bf_bridge_read_at.restype = ctypes.c_int
    lib.nc_bf_bridge_state_packet.argtypes = [_double_p, _double_p, ctypes.c_double, _double_p]
    lib.nc_bf_bridge_close.argtypes = [ctypes.c_void_p]
    return lib


def _doubles(values: typing.Sequence[float], n: int) -> np.ndarray:
    return np.ascontiguousarray(values, np.float64).reshape(n)


def state_packet(state: typing.Sequence[float], specific_force_flu: typing.Sequence[float],
                 time_s: float) -> np.ndarray:
    """The 18 doubles Betaflight is sent for a vehicle state (17 values) and its specific force (FLU)."""
    out = np.zeros(18)
    s, f = _doubles(state, 17), _doubles(specific_force_flu, 3)
    load().nc_bf_bridge_state_packet(s.ctypes.data_as(_double_p), f.ctypes.data_as(_double_p), float(time_s),
                                     out.ctypes.data_as(_double_p))
    return out


class Bridge:
    """The airframe, held at `spawn` [x, y, z, yaw] until `fly()`; `read()` gives its state as the thread left it."""

    def __init__(self, spawn: typing.Sequence[float], reply_timeout_s: float, max_behind_s: float,
                 plant: typing.Sequence[float] | None = None, host: str = "127.0.0.1",
                 state_port: int = STATE_PORT, motor_port: int = MOTOR_PORT) -> None:
        self._lib = load()
        err = ctypes.create_string_buffer(256)
        spawn_values = _doubles(spawn, 4)
        plant_values = None if plant is None else _doubles(plant, bindings.PLANT_SIZE)
        self._handle = self._lib.nc_bf_bridge_open(
            host.encode(), state_port, motor_port, reply_timeout_s, max_behind_s,
            spawn_values.ctypes.data_as(_double_p),
            None if plant_values is None else plant_values.ctypes.data_as(_double_p), err, len(err))
        if not self._handle:
            raise BridgeError(f"the Betaflight bridge did not open: {err.value.decode()}")
        self.state = np.zeros(17)
        self.motor_output = np.zeros(4)
        self.stats = Stats()

    def start(self) -> None:
        if self._lib.nc_bf_bridge_start(self._handle) != 0:
            raise BridgeError("the Betaflight bridge's thread did not start")

    def reset(self, spawn: typing.Sequence[float]) -> None:
        values = _doubles(spawn, 4)
        if self._lib.nc_bf_bridge_reset(self._handle, values.ctypes.data_as(_double_p)) != 0:
            raise BridgeError(f"spawn {values} is not finite")

    def hold_state(self, state: typing.Sequence[float]) -> None:
        """Held at a state (17 values), its body rates read by Betaflight's gyro."""
        values = _doubles(state, 17)
        if self._lib.nc_bf_bridge_hold_state(self._handle, values.ctypes.data_as(_double_p)) != 0:
            raise BridgeError(f"state {values} is not finite")

    def hold(self) -> None:
        self._lib.nc_bf_bridge_hold(self._handle)

    def fly(self) -> None:
        self._lib.nc_bf_bridge_fly(self._handle)

    def read(self) -> np.ndarray:
        """Update and return self.state (and self.motor_output, self.stats)."""
        self._lib.nc_bf_bridge_read(self._handle, self.state.ctypes.data_as(_double_p),
                                    self.motor_output.ctypes.data_as(_double_p), ctypes.byref(self.stats))
        return self.state

    def read_at(self, t_monotonic_s: float) -> tuple[np.ndarray, int]:
        """The model's state as it was at a time.monotonic() time (the newest 1 ms step at or before it, from the
        last 64 steps), and 0; 1 when the time is at or after the newest step (the newest given); -1 when it is
        older than the steps kept, or the state was set since (the current one given)."""
        state = np.zeros(17)
        status = self._lib.nc_bf_bridge_read_at(self._handle, float(t_monotonic_s), state.ctypes.data_as(_double_p))
        return state, status

    def close(self) -> None:
        if self._handle:
            self._lib.nc_bf_bridge_close(self._handle)
            self._handle = None

    def __enter__(self) -> Bridge:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
