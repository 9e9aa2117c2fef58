"""Betaflight's SITL flying our airframe through the physics bridge, measured: run inside a private network
namespace by tests/test_betaflight.py (`python tests/betaflight_flight.py WORKDIR` prints one JSON line).

1. Frames, axis by axis, as Betaflight reports them over MSP: the held vehicle tilted and turning about each axis.
2. The throttle map identified (radio.identify_throttle).
3. Armed and flown by a ground-station pilot (level and hold 2 m: rates and collective thrust on the radio path),
   with a rate step on each axis.
4. The radio goes quiet: Betaflight's RX-loss failsafe, and when its motors stop.
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

from netcatch import params as params_mod
from netcatch.groundstation.betaflight import bridge, fc_config, radio, sitl, step_response

HOVER_Z_M = step_response.HOVER_Z_M


def held_state(roll_deg: float = 0.0, nose_down_deg: float = 0.0, ccw_deg: float = 0.0,
               rates: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> np.ndarray:
    """Level at 2 m, turned about one FLU axis, with body rates."""
    state = np.zeros(17)
    state[2] = HOVER_Z_M
    angle, axis = next(((a, k) for k, a in enumerate((roll_deg, nose_down_deg, ccw_deg)) if a), (0.0, 0))
    state[6] = math.cos(math.radians(angle) / 2)
    state[7 + axis] = math.sin(math.radians(angle) / 2)
    state[10:13] = rates
    return state


def pilot(state: np.ndarray, gravity: float, step: tuple[float, float, float] | None) -> list[float]:
    """step_response's pilot (hold 2 m, level the vehicle); a step replaces its rate on the step's axis."""
    command = step_response.level_and_hold(state, gravity)
    if step is not None:
        command[1:] = [s if s else r for s, r in zip(step, command[1:], strict=True)]
    return command


def main() -> int:
    workdir = Path(sys.argv[1])
    p = params_mod.load()
    g = p.sim.gravity_m_s2
    out: dict[str, object] = {}
    configured = fc_config.configure(workdir, p)
    proc = configured["process"]
    out["starts_discarded"] = configured["starts_discarded"]
    # In real time, as in a session: the SITL's threads, this process and so the bridge's thread (started below)
    # and the radio's, at SCHED_FIFO 20 when permitted (the test machine is loaded by other tests)
    out["realtime"] = sitl.set_realtime(proc, 20)
    if out["realtime"]:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(20))
    try:
        with bridge.Bridge([0.0, 0.0, HOVER_Z_M, 0.0], p.betaflight.bridge_reply_timeout_s,
                           p.betaflight.bridge_max_behind_s) as b:
            b.start()
            status = radio.connect(sitl.MSP_PORT, 10.0)
            radio_port = radio.connect(fc_config.radio_port(p), 10.0)
            status.set_clock()
            clock_start = (time.monotonic(), status.clock_s())
            frames = []
            for name, state in [("roll right 20", held_state(roll_deg=20)),
                                ("nose down 20", held_state(nose_down_deg=20)),
                                ("counter-clockwise 30", held_state(ccw_deg=30)),
                                ("roll rate +1", held_state(rates=(1.0, 0.0, 0.0))),
                                ("pitch rate +1", held_state(rates=(0.0, 1.0, 0.0))),
                                ("yaw rate +1", held_state(rates=(0.0, 0.0, 1.0)))]:
                b.hold_state(state)
                time.sleep(0.3)
                acc, gyro = status.raw_imu()
                frames.append({"pose": name, "attitude_deg": status.attitude_deg(), "acc": acc, "gyro": gyro})
            out["frames"] = frames
            clocks = [(time.monotonic(), status.clock_s())]
            b.reset([0.0, 0.0, HOVER_Z_M, 0.0])

            t0 = time.monotonic()
            throttle = radio.identify_throttle(p, status, radio_port)
            out["throttle"] = {"channels": throttle.channels, "outputs": throttle.outputs,
                               "hover_channel": throttle.hover_channel(g), "identify_s": time.monotonic() - t0}

            clocks.append((time.monotonic(), status.clock_s()))
            r = radio.Transmitter(radio_port, radio.encoder(p, throttle))
            try:
                radio.arm(status, lambda on: setattr(r, "switch", on))
                r.armed = True
            except radio.RadioError as exc:
                out["arm_error"] = str(exc)
            out["armed"] = r.armed
            b.fly()
            trace, motors = [], []
            t_fly = time.monotonic()
            schedule = [(3.0, None), (0.25, (1.0, 0.0, 0.0)), (1.0, None), (0.25, (0.0, 1.0, 0.0)), (1.0, None),
                        (0.25, (0.0, 0.0, 1.0)), (1.0, None)]
            for phase, (seconds, step) in enumerate(schedule):
                end = time.monotonic() + seconds
                while time.monotonic() < end:
                    s = b.read().copy()
                    r.command = pilot(s, g, step)
                    trace.append([time.monotonic() - t_fly, phase, *s[:13].tolist(), *b.motor_output.tolist()])
                    if step in ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0)):  # Betaflight's own motor report, the packet
                        reported = list(status.motors())
                        b.read()
                        motors.append([reported, b.motor_output.tolist()])
                    time.sleep(0.005)
            out["trace"] = trace
            out["motors_while_stepping"] = motors

            clocks.append((time.monotonic(), status.clock_s()))
            r.sending = False  # the transmitter goes quiet
            quiet_s = r.last_sent_s
            failsafe = []
            while time.monotonic() - quiet_s < 6.0:
                st = status.status()
                b.read()
                failsafe.append([time.monotonic() - quiet_s, st.armed, st.arming_disabled_by,
                                 b.motor_output.tolist(), float(b.state[2])])
                time.sleep(0.02)
            out["failsafe"] = failsafe
            r.alive = False
            b.read()
            out["bridge"] = b.stats.as_dict()
            clocks.append((time.monotonic(), status.clock_s()))
            out["clocks"] = [(a - clock_start[0], c - clock_start[1]) for a, c in clocks]
            out["betaflight_clock_rate"] = (status.clock_s() - clock_start[1]) / (time.monotonic() - clock_start[0])
    finally:
        sitl.stop(proc)
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
