"""The radio path into Betaflight: the flight computer's commands (NC_POLICY_IO, 100 Hz) become RC channels, sent
as MSP_SET_RAW_RC on Betaflight's radio UART, one frame per command and nothing when no command comes (then
Betaflight's own RX-loss failsafe takes over, as it would when a transmitter goes quiet). NC_RC_FRAME logs each
frame.

At start it identifies the throttle map: with the vehicle held level and at rest (Betaflight sees no rotation, so
its PID loop adds nothing), it arms Betaflight, steps the throttle channel over its range and reads Betaflight's
motor outputs (MSP_MOTOR) at each step, then disarms; rc.ThrottleMap joins that curve to our motor model. The
map is written to --throttle-map (JSON) and used for every command after.

Arming is Betaflight's: the ARM switch (AUX) goes high with the throttle low when the flight computer enables its
motors and stays high while it does; Betaflight's arming checks decide. The flight computer's kill or motors-off
is the switch going low: Betaflight disarms. Its FAILSAFE_LAND (a request to the board, which Betaflight has no mode
for) is flown from here: the board's land law on the mocap estimate, through Betaflight's rate loop.
"""

from __future__ import annotations

import itertools
import json
import os
import threading
import time
import typing
from pathlib import Path

import numpy as np

from netcatch import params as params_mod
from netcatch.groundstation import process
from netcatch.groundstation.betaflight import bridge, fc_config, msp, rc, sitl
from netcatch.groundstation.supervisor_states import FC_ACTIVE, FC_FAILSAFE_LAND
from netcatch.sim_c import bindings

IDENTIFY_STEP_CHANNELS = 50  # Betaflight's throttle path bends at min_check (1050) and max_check (1900)
IDENTIFY_SETTLE_S = 0.06
IDENTIFY_TOLERANCE = 0.0015  # one unit of Betaflight's motor output (0.001), read a moment apart


class RadioError(RuntimeError):
    pass


def connect(place: str | int, timeout_s: float) -> msp.MspClient:
    """msp.connect, its failure a RadioError."""
    try:
        return msp.connect(place, timeout_s)
    except msp.MspError as exc:
        raise RadioError(str(exc)) from exc


def wait_ready(status_port: msp.MspClient, radio_port: msp.MspClient, frame: typing.Callable[[], list[int]],
               timeout_s: float) -> msp.Status:
    """Send `frame()` at 100 Hz until nothing but the ARM switch itself keeps Betaflight from arming."""
    started = time.monotonic()
    try:
        clock_started = status_port.clock_s()
    except msp.MspError:  # not set yet: start it (Betaflight runs it on its own clock, for the message below)
        status_port.set_clock()
        clock_started = status_port.clock_s()
    while True:
        radio_port.set_raw_rc(rc.raw_rc_payload(frame()))
        st = status_port.status()
        if set(st.arming_disabled_by) <= {"ARM_SWITCH"}:
            return st
        if time.monotonic() > started + timeout_s:
            raise RadioError(f"Betaflight still refuses to arm after {timeout_s:.0f} s: {st.arming_disabled_by} "
                             f"(its clock advanced {status_port.clock_s() - clock_started:.3f} s meanwhile)")
        time.sleep(0.01)


SWITCH_CYCLE_FLAGS = {"ARM_SWITCH", "NOT_DISARMED"}  # Betaflight wants the switch seen low (again) first
SWITCH_LOW_S = 0.3


def arm(status_port: msp.MspClient, set_switch: typing.Callable[[bool], None], timeout_s: float = 5.0) -> msp.Status:
    """Arm as a pilot does: the switch low, then high (throttle low: `set_switch(True)` must send it so until
    Betaflight is armed); cycled again when Betaflight says the switch must be seen low first (it was high when the
    RX came back, or when something else kept it from arming). RadioError naming the flags when it will not arm."""
    deadline = time.monotonic() + timeout_s
    while True:
        set_switch(False)
        time.sleep(SWITCH_LOW_S)
        set_switch(True)
        while True:
            st = status_port.status()
            if st.armed:
                return st
            if time.monotonic() > deadline:
                raise RadioError(f"Betaflight did not arm on the switch: {st.arming_disabled_by}")
            if SWITCH_CYCLE_FLAGS & set(st.arming_disabled_by):
                break
            time.sleep(0.02)


def identify_throttle(p: params_mod.Params, status_port: msp.MspClient, radio_port: msp.MspClient,
                      timeout_s: float = 30.0) -> rc.ThrottleMap:
    """Arm the held vehicle, step the throttle channel 1000..2000 and read Betaflight's motor outputs, disarm."""
    b = p.betaflight
    arm_us = (b.arm_range_us[0] + b.arm_range_us[1]) // 2
    centre = [rc.CHANNEL_MID, rc.CHANNEL_MID]

    def frame(throttle: int, armed: bool) -> list[int]:
        aux = [rc.CHANNEL_MIN] * max(4, b.arm_aux_channel)
        aux[b.arm_aux_channel - 1] = arm_us if armed else rc.CHANNEL_MIN
        return [*centre, throttle, rc.CHANNEL_MID, *aux]

    wait_ready(status_port, radio_port, lambda: frame(rc.CHANNEL_MIN, False), timeout_s)
    switch = [False]
    stop = threading.Event()

    def send_switch() -> None:  # frames at 100 Hz while arming: Betaflight counts a gap of 100 ms as RX loss
        while not stop.is_set():
            radio_port.set_raw_rc(rc.raw_rc_payload(frame(rc.CHANNEL_MIN, switch[0])))
            time.sleep(0.01)

    sender = threading.Thread(target=send_switch, daemon=True)
    sender.start()
    try:
        arm(status_port, lambda on: switch.__setitem__(0, on))
    finally:
        stop.set()
        sender.join()
    channels, outputs = [], []
    try:
        for throttle in range(rc.CHANNEL_MIN, rc.CHANNEL_MAX + 1, IDENTIFY_STEP_CHANNELS):
            # settled: Betaflight smooths its RC input, so the outputs are read until two reads 20 ms apart agree
            # to a unit (its smoothing follows the frames' arrival, which jitters on a loaded machine)
            values, previous, give_up = None, None, time.monotonic() + 2.0
            settle = time.monotonic() + IDENTIFY_SETTLE_S
            while previous is None or max(abs(a - b) for a, b in zip(values, previous, strict=True)) > 1 or \
                    time.monotonic() < settle:
                for _ in range(2):
                    radio_port.set_raw_rc(rc.raw_rc_payload(frame(throttle, True)))
                    time.sleep(0.01)
                previous, values = values, status_port.motors()
                if time.monotonic() > give_up:
                    raise RadioError(f"Betaflight's motor outputs do not settle at throttle {throttle}")
            if max(values) - min(values) > 1:
                raise RadioError(f"the motors differ at throttle {throttle} ({values}): the PID loop is acting, "
                                 "so the vehicle is not held")
            channels.append(throttle)
            outputs.append((sum(values) / 4.0 - rc.CHANNEL_MIN) / 1000.0)
    finally:  # disarmed before anything else is sent (the switch low, until Betaflight says so)
        deadline = time.monotonic() + 2.0
        while time.monotonic() < deadline:
            radio_port.set_raw_rc(rc.raw_rc_payload(frame(rc.CHANNEL_MIN, False)))
            time.sleep(0.01)
            if not status_port.status().armed:
                break
    # (equal outputs at the bottom, where Betaflight idles, are kept: the map's inverse takes the first). A read one
    # unit below the one before (Betaflight's output moving by a unit between the two reads) is taken as equal to it.
    measured = [min(1.0, max(0.0, u)) for u in outputs]
    if any(b < a - IDENTIFY_TOLERANCE for a, b in itertools.pairwise(measured)):
        pairs = list(zip(channels, measured, strict=True))
        raise RadioError(f"Betaflight's motor outputs fell as the throttle rose ({pairs}): its PID loop or a mixer "
                         "setting is acting on the throttle")
    return throttle_map(p, channels, np.maximum.accumulate(measured).tolist())


def throttle_map(p: params_mod.Params, channels: typing.Sequence[int],
                 outputs: typing.Sequence[float]) -> rc.ThrottleMap:
    """Betaflight's motor output at each throttle channel value, with our motor model (speed at full output,
    thrust coefficient, mass): the thrust each channel value gives."""
    return rc.ThrottleMap(tuple(int(c) for c in channels), tuple(float(u) for u in outputs),
                          speed_full_rad_s=bridge.speed_full_rad_s(p),
                          thrust_coeff_n_per_rad_s2=p.vehicle.thrust_coeff_n_per_rad_s2, mass_kg=p.vehicle.mass_kg)


class Transmitter:
    """The radio path outside a session (step responses, tests): a thread sending `command` as an RC frame every
    10 ms while `sending`, the ARM switch as `switch`, the throttle low while the switch is high and Betaflight not
    yet `armed` (it arms only at low throttle)."""

    def __init__(self, port: msp.MspClient, enc: rc.Encoder) -> None:
        self.port, self.enc = port, enc
        self.command, self.switch, self.armed = [9.81, 0.0, 0.0, 0.0], False, False
        self.sending, self.alive, self.last_sent_s = True, True, 0.0
        threading.Thread(target=self.run, daemon=True).start()

    def run(self) -> None:
        due = time.monotonic()
        while self.alive:
            if self.sending:
                channels = self.enc.channels(self.command, self.switch)
                if self.switch and not self.armed:
                    channels[2] = rc.CHANNEL_MIN
                self.port.set_raw_rc(rc.raw_rc_payload(channels))
                self.last_sent_s = time.monotonic()
            due += 0.01
            time.sleep(max(0.0, due - time.monotonic()))


def load_throttle_map(p: params_mod.Params, path: Path) -> rc.ThrottleMap:
    """A throttle map as --throttle-map writes it (channels and Betaflight's outputs), with our motor model."""
    try:
        data = json.loads(path.read_text())
        return throttle_map(p, data["channels"], data["outputs"])
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise RadioError(f"{path}: not a throttle map ({exc})") from exc


def encoder(p: params_mod.Params, throttle: rc.ThrottleMap) -> rc.Encoder:
    r = fc_config.rates(p)
    b = p.betaflight
    return rc.Encoder(r["roll"], r["pitch"], r["yaw"], throttle, b.arm_aux_channel,
                      (b.arm_range_us[0] + b.arm_range_us[1]) // 2)


class RadioProcess(process.Process):
    name = "radio"
    world = True  # the transmitter: in a lab a module of its own timing (an ELRS TX), not the ground station's load
    tick_hz = 10.0  # Betaflight's status, polled over MSP on its configuration UART

    def __init__(self, args: typing.Any) -> None:
        super().__init__(args.lcm_url)
        p = params_mod.load(args.params)
        if args.wait_for:  # the SITL configured and read back (its CLI sessions hold the MSP port until then)
            deadline = time.monotonic() + args.connect_timeout_s
            while not Path(args.wait_for).exists():
                if time.monotonic() > deadline:
                    raise RadioError(f"{args.wait_for} did not appear in {args.connect_timeout_s:.0f} s")
                time.sleep(0.1)
        if args.board:  # a board's one MSP port (its USB) carries both, Betaflight's serial task at 500 Hz
            self.status_port = self.radio_port = connect(args.board, args.connect_timeout_s)
        else:  # the SITL: status and CLI on UART1, the radio on its own UART
            self.status_port = connect(sitl.MSP_PORT, args.connect_timeout_s)
            self.radio_port = connect(fc_config.radio_port(p), args.connect_timeout_s)
        t0 = time.monotonic()
        if args.throttle_map_from:
            self.throttle = load_throttle_map(p, Path(args.throttle_map_from))
        elif args.board and not args.identify_on_board:
            raise RadioError("--board needs --throttle-map-from FILE (a map identified before, e.g. a session's "
                             "betaflight/throttle_map.json or a thrust stand's), or --identify-on-board with the "
                             "propellers off: identifying arms the board and runs its motors to full throttle")
        else:
            self.throttle = identify_throttle(p, self.status_port, self.radio_port)
        self.identify_s = time.monotonic() - t0
        self.hover_channel = self.throttle.hover_channel(p.sim.gravity_m_s2)
        if args.throttle_map:
            out = Path(args.throttle_map)
            tmp = out.with_name(f".{out.name}.{os.getpid()}")
            tmp.write_text(json.dumps({"channels": self.throttle.channels, "outputs": self.throttle.outputs,
                                       "hover_channel": self.hover_channel, "identify_s": round(self.identify_s, 2)},
                                      indent=1))
            tmp.replace(out)
        self.encoder = encoder(p, self.throttle)
        self.status = self.status_port.status()
        self.frames = self.refused = self.send_errors = self.land_frames = self.switch_cycles = 0
        self.switch_low_until_s = 0.0
        self.estimate: np.ndarray | None = None
        self.detail = f"hover at throttle {self.hover_channel}"
        self.on("NC_POLICY_IO", self.on_command)
        self.on("NC_ESTIMATE", self.on_estimate)

    def on_estimate(self, msg: typing.Any) -> None:
        if msg.valid:
            state = np.zeros(17)
            state[0:3], state[3:6], state[6:10] = msg.position_m, msg.velocity_m_s, msg.quaternion_wxyz
            state[10:13] = msg.body_rate_rad_s
            self.estimate = state

    def arm_switch(self, want: bool) -> bool:
        """The ARM switch as a pilot works it: high while armed or arming, low when not wanted, and low again for
        SWITCH_LOW_S when Betaflight says it must be seen low first (ARM_SWITCH, NOT_DISARMED)."""
        now = time.monotonic()
        if not want or self.status.armed:
            return want
        if now < self.switch_low_until_s:
            return False
        if SWITCH_CYCLE_FLAGS & set(self.status.arming_disabled_by):
            self.switch_low_until_s = now + SWITCH_LOW_S
            self.switch_cycles += 1
            return False
        return True

    def on_command(self, msg: typing.Any) -> None:
        want = bool(msg.motors_enabled) and msg.mode in (FC_ACTIVE, FC_FAILSAFE_LAND)
        command = list(msg.command)
        if msg.mode == FC_FAILSAFE_LAND and self.estimate is not None:
            # The flight computer asks the board to land; Betaflight has no such mode, so the ground station flies
            # the board's land law (sim_c/nc_land.h: level, sink at the land-mode rate) on the mocap estimate.
            command = bindings.land_command(self.estimate).tolist()
            self.land_frames += 1
        switch = self.arm_switch(want)
        try:
            channels = self.encoder.channels(command, switch)
        except ValueError:
            self.refused += 1  # counted; no frame: a silence Betaflight's failsafe deals with
            return
        if switch and not self.status.armed:
            channels[2] = rc.CHANNEL_MIN  # Betaflight arms only at low throttle
        try:
            self.radio_port.set_raw_rc(rc.raw_rc_payload(channels))
        except (OSError, msp.MspError):
            self.send_errors += 1
            self.health = process.HEALTH_FAILED
            return
        self.frames += 1
        frame = self.message("NC_RC_FRAME")
        frame.input_utime = msg.input_utime
        frame.command = command
        frame.channels = (channels + [rc.CHANNEL_MIN] * 8)[:8]
        frame.arm_requested = switch
        frame.armed, frame.cycle_us = self.status.armed, min(self.status.cycle_us, 32767)
        frame.arming_disabled = sum(1 << msp.ARMING_DISABLE_FLAGS.index(f) for f in self.status.arming_disabled_by
                                    if f in msp.ARMING_DISABLE_FLAGS)
        self.publish("NC_RC_FRAME", frame)

    def tick(self, now_s: float) -> None:
        try:
            self.status = self.status_port.status()
        except (OSError, msp.MspError):
            self.health = process.HEALTH_FAILED
            self.detail = "Betaflight does not answer MSP"
            return
        state = "armed" if self.status.armed else f"disarmed ({', '.join(self.status.arming_disabled_by) or 'ok'})"
        self.detail = f"{state}, PID loop {self.status.cycle_us} us, {self.frames} frames"

    def stats(self) -> dict[str, typing.Any]:
        return {"frames": self.frames, "refused_commands": self.refused, "send_errors": self.send_errors,
                "land_frames": self.land_frames, "switch_cycles": self.switch_cycles,
                "hover_channel": self.hover_channel,
                "throttle_map": {"channels": self.throttle.channels, "outputs": self.throttle.outputs},
                "identify_s": round(self.identify_s, 2)}


def main(argv: list[str] | None = None) -> int:
    parser = process.base_parser(__doc__.splitlines()[0])
    parser.add_argument("--connect-timeout-s", type=float, default=60.0)
    parser.add_argument("--wait-for", default=None, help="start once this file exists (the SITL's configuration)")
    parser.add_argument("--throttle-map", default=None, help="write the throttle map used here (JSON)")
    parser.add_argument("--board", default=None,
                        help="Betaflight on a board: a serial device (/dev/ttyACM0, DEVICE@BAUD) or tcp:PORT, its one "
                             "MSP port for status and RC (default: the SITL's UART1 and radio UART)")
    parser.add_argument("--throttle-map-from", default=None,
                        help="use this throttle map (a --throttle-map file) instead of identifying one")
    parser.add_argument("--identify-on-board", action="store_true",
                        help="with --board: identify the throttle map on it (arms it and runs its motors to full: "
                             "propellers off)")
    args = parser.parse_args(argv)
    try:
        proc = RadioProcess(args)
    except (RadioError, OSError, msp.MspError, ValueError) as exc:
        print(f"radio: {exc}", flush=True)
        return 1
    return proc.run()


if __name__ == "__main__":
    raise SystemExit(main())
