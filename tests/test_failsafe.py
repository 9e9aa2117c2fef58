"""The airframe board's failsafe land mode (sim_c/nc_land.c) judged by its physical outcome on the 1 kHz model:
from the states the failsafe reports of the reliability issue (a 35 deg tilt falling at 3.7 m/s, 66 deg at
5.2 m/s with a roll rate, descending at 1.45 m/s from 1.34 m, upside down) it is level (tilt < 10 deg) within
0.5 s and stays level, and touches down at <= 1 m/s. The old failsafe command (thrust g, zero rates) run on the
same states shows what the check catches: it keeps the tilt and hits the floor fast."""

from __future__ import annotations

import math

import numpy as np
import pytest

from netcatch import params as params_mod
from netcatch.groundstation import landing
from netcatch.sim_c import bindings

# (roll deg, pitch deg, roll rate rad/s, height m, vertical speed m/s, horizontal speed m/s)
BAD_STATES = [(35.0, 0.0, 0.0, 1.5, -3.7, 2.0), (66.0, 10.0, 6.0, 2.7, -5.2, 3.0), (0.0, 0.0, 0.0, 1.34, -1.45, 0.0),
              (170.0, 0.0, -6.0, 2.0, 0.0, 4.0), (10.0, -20.0, 3.0, 0.6, 2.0, 1.0), (30.0, 30.0, 6.0, 1.0, -4.0, 5.0)]


def start(roll_deg: float, pitch_deg: float, rate: float, z: float, vz: float, vxy: float) -> bindings.Vehicle:
    vehicle = bindings.Vehicle([0.0, 0.0, z, 0.4])
    s = vehicle.state.copy()
    r, p, y = (math.radians(a) / 2 for a in (roll_deg, pitch_deg, 23.0))
    # q = Rz(yaw) Ry(pitch) Rx(roll)
    s[6:10] = [math.cos(r) * math.cos(p) * math.cos(y) + math.sin(r) * math.sin(p) * math.sin(y),
               math.sin(r) * math.cos(p) * math.cos(y) - math.cos(r) * math.sin(p) * math.sin(y),
               math.cos(r) * math.sin(p) * math.cos(y) + math.sin(r) * math.cos(p) * math.sin(y),
               math.cos(r) * math.cos(p) * math.sin(y) - math.sin(r) * math.sin(p) * math.cos(y)]
    s[3:6] = [vxy, 0.0, vz]
    s[10:13] = [rate, -rate / 2, 1.0]
    vehicle.load(s)
    return vehicle


def fly(vehicle: bindings.Vehicle, step: object, limit_s: float = 30.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    times, tilts, states = [], [], []
    t = 0.0
    while vehicle.state[2] > 0.0 and t < limit_s:
        assert step(vehicle) == 0  # type: ignore[operator]
        t += 0.005
        times.append(t)
        tilts.append(landing.tilt_deg(vehicle.state[6:10]))
        states.append(vehicle.state.copy())
    return np.array(times), np.array(tilts), np.array(states)


@pytest.mark.parametrize("bad", BAD_STATES, ids=lambda b: f"tilt{b[0]:.0f}_vz{b[4]}")
def test_land_mode_levels_within_half_a_second_and_touches_down_slowly(bad):
    p = params_mod.load()
    times, tilts, states = fly(start(*bad), lambda v: v.step_land(5))
    assert states[-1][2] <= 0.0, "never reached the floor"
    assert np.all(tilts[times >= landing.LEVEL_WITHIN_S] < landing.LEVEL_TILT_DEG)
    touchdown = -states[-1][5]
    assert touchdown <= landing.TOUCHDOWN_MAX_M_S
    # the sink it holds is the land-mode descent speed plus the board's climb-rate error (it reads slow)
    sink = p.flight_controller.descent_speed_m_s + p.flight_controller.climb_rate_estimate_error_m_s
    assert touchdown == pytest.approx(sink, abs=0.05)
    # it stays level at the board's attitude-estimate error, not at zero: the board flies on its own estimate
    settled = tilts[times >= 1.0]
    if len(settled):
        assert np.median(settled) == pytest.approx(math.degrees(p.flight_controller.attitude_estimate_error_rad),
                                                   abs=0.3)


def test_the_old_hover_command_does_not_level():
    """Thrust g and zero body rates (the FAILSAFE_HOVER of before) freeze the tilt: the vehicle falls."""
    p = params_mod.load()
    hover = np.array([p.sim.gravity_m_s2, 0.0, 0.0, 0.0])
    _, tilts, states = fly(start(35.0, 0.0, 0.0, 1.5, -3.7, 2.0), lambda v: v.step(hover, 5))
    assert tilts[-1] > landing.LEVEL_TILT_DEG
    assert -states[-1][5] > 2.0 * landing.TOUCHDOWN_MAX_M_S


def test_land_mode_uses_no_command_delay():
    """The board's levelling acts within 10 ms (onboard); the same roll command sent as a rate-mode command has
    no effect yet (it is still in the 20 ms delay line)."""
    vehicle = start(40.0, 0.0, 0.0, 3.0, 0.0, 0.0)
    vehicle.step_land(10)
    assert vehicle.state[10] < -0.1  # rolling back towards level
    delayed = start(40.0, 0.0, 0.0, 3.0, 0.0, 0.0)
    delayed.step([9.81, -6.0, 0.0, 0.0], 10)
    assert delayed.state[10] == 0.0
