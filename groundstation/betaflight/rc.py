"""The radio path into Betaflight: RC channels as a pilot's sticks would set them, sent as MSP_SET_RAW_RC.

Channels are integers in [1000, 2000] (Betaflight's PWM range), in Betaflight's default map AETR1234: roll,
pitch, throttle, yaw, then AUX1... A body rate becomes the channel whose setpoint, computed as Betaflight computes
it (fc/rc.c, `rates_type = ACTUAL`, expo 0, deadband 0, in float32), is nearest to the wanted rate.
"""

from __future__ import annotations

import dataclasses
import math
import struct
from collections.abc import Sequence

import numpy as np

CHANNEL_MIN, CHANNEL_MID, CHANNEL_MAX = 1000, 1500, 2000
MAX_CHANNELS = 18  # Betaflight's MAX_SUPPORTED_RC_CHANNEL_COUNT
MSP_SET_RAW_RC = 200

_F = np.float32


@dataclasses.dataclass(frozen=True)
class ActualRates:
    """One axis of Betaflight's ACTUAL rates with expo 0: `rc_rate` (its *_rc_rate, centre sensitivity in
    10 deg/s), `srate` (*_srate, the rate at full stick in 10 deg/s), `rate_limit_deg_s` (*_rate_limit)."""

    rc_rate: int
    srate: int
    rate_limit_deg_s: int

    def __post_init__(self) -> None:
        if not (1 <= self.rc_rate <= 255 and 0 <= self.srate <= 255 and 200 <= self.rate_limit_deg_s <= 1998):
            raise ValueError(f"rates outside Betaflight's ranges: {self}")

    def setpoint_deg_s(self, channel: int, negate: bool = False) -> float:
        """Betaflight's setpoint for a stick channel (float32 as in fc/rc.c; `negate`: the yaw axis, whose
        rcCommand Betaflight negates unless yaw_control_reversed)."""
        rc = min(max(_F(channel) - _F(CHANNEL_MID), _F(-500.0)), _F(500.0))
        if negate:
            rc = -rc
        x = _F(rc) / _F(500.0)
        expof = _F(abs(x)) * (_F(x) * _F(1.0))
        centre = _F(self.rc_rate) * _F(10.0)
        movement = max(_F(0.0), _F(self.srate) * _F(10.0) - centre)
        rate = x * centre + movement * expof
        limit = _F(self.rate_limit_deg_s)
        return float(min(max(_F(rate), -limit), limit))

    def channel_for(self, rate_deg_s: float, negate: bool = False) -> int:
        """The channel whose setpoint is nearest to `rate_deg_s` (clamped to what the stick can reach; ties to
        the smaller magnitude). ValueError for a non-finite rate."""
        if not math.isfinite(rate_deg_s):
            raise ValueError(f"a rate of {rate_deg_s} deg/s is no command")
        r = -rate_deg_s if negate else rate_deg_s
        c = self.rc_rate * 10.0
        s = max(0.0, self.srate * 10.0 - c)
        a = abs(r)
        x = a / c if s == 0.0 else (-c + math.sqrt(c * c + 4.0 * s * a)) / (2.0 * s)
        guess = CHANNEL_MID + math.copysign(min(500.0, 500.0 * x), r)
        best: tuple[tuple[float, int], int] | None = None
        base = math.floor(guess)
        for candidate in range(base - 1, base + 3):
            ch = min(max(candidate, CHANNEL_MIN), CHANNEL_MAX)
            err = abs(self.setpoint_deg_s(ch, negate) - rate_deg_s)
            key = (err, abs(ch - CHANNEL_MID))
            if best is None or key < best[0]:
                best = (key, ch)
        assert best is not None
        return best[1]


def raw_rc_payload(channels: Sequence[int]) -> bytes:
    """MSP_SET_RAW_RC's payload: u16 little-endian per channel. ValueError for a channel that is not an integer in
    [1000, 2000] or more than 18 channels: no frame is ever built from an out-of-range value."""
    if not 1 <= len(channels) <= MAX_CHANNELS:
        raise ValueError(f"{len(channels)} channels: Betaflight takes 1 to {MAX_CHANNELS}")
    for k, ch in enumerate(channels):
        if isinstance(ch, bool) or not isinstance(ch, (int, np.integer)) or not CHANNEL_MIN <= ch <= CHANNEL_MAX:
            raise ValueError(f"channel {k + 1} = {ch!r}: not an integer in [{CHANNEL_MIN}, {CHANNEL_MAX}]")
    return struct.pack(f"<{len(channels)}H", *(int(c) for c in channels))


@dataclasses.dataclass(frozen=True)
class ThrottleMap:
    """Collective thrust (mass-normalised, m/s^2) <-> throttle channel, identified: `channels` (increasing) and the
    motor output Betaflight gave at each with no PID correction (`outputs`, 0..1, measured on the held vehicle),
    joined by our motor model (an output u spins a rotor at u * speed_full_rad_s, whose thrust is k_f speed^2):
    c = 4 k_f (u speed_full)^2 / m. Between samples the output is interpolated linearly (Betaflight's throttle path is
    piecewise linear)."""

    channels: tuple[int, ...]
    outputs: tuple[float, ...]
    speed_full_rad_s: float
    thrust_coeff_n_per_rad_s2: float
    mass_kg: float

    def __post_init__(self) -> None:
        ch, out = np.asarray(self.channels), np.asarray(self.outputs)
        if len(ch) < 2 or len(ch) != len(out) or np.any(np.diff(ch) <= 0) or np.any(np.diff(out) < 0):
            raise ValueError("a throttle map needs increasing channels whose outputs never fall")
        if not (np.all(np.isfinite(out)) and out.min() >= 0.0 and out.max() <= 1.0):
            raise ValueError("motor outputs outside 0..1")

    def output(self, channel: float) -> float:
        return float(np.interp(channel, self.channels, self.outputs))

    def thrust_m_s2(self, channel: float) -> float:
        """The collective thrust the channel gives, in steady state."""
        speed = self.output(channel) * self.speed_full_rad_s
        return 4.0 * self.thrust_coeff_n_per_rad_s2 * speed * speed / self.mass_kg

    def channel_for(self, thrust_m_s2: float) -> int:
        """The channel whose thrust is nearest (clamped to what the throttle reaches). ValueError when not finite."""
        if not math.isfinite(thrust_m_s2):
            raise ValueError(f"a collective thrust of {thrust_m_s2} m/s^2 is no command")
        u = math.sqrt(max(0.0, thrust_m_s2) * self.mass_kg / (4.0 * self.thrust_coeff_n_per_rad_s2)) / \
            self.speed_full_rad_s
        lo, hi = self.channels[0], self.channels[-1]
        if u <= self.outputs[0]:  # at or below idle: the lowest channel (Betaflight idles up to min_check)
            return lo
        guess = int(np.clip(round(float(np.interp(u, self.outputs, self.channels))), lo, hi))
        candidates = range(max(lo, guess - 2), min(hi, guess + 2) + 1)
        return min(candidates, key=lambda ch: (abs(self.thrust_m_s2(ch) - thrust_m_s2), ch))

    def hover_channel(self, gravity_m_s2: float) -> int:
        return self.channel_for(gravity_m_s2)


@dataclasses.dataclass(frozen=True)
class Encoder:
    """A (collective thrust, body rates FLU) command and the arming switch -> RC channels, AETR then AUX1...: the
    sticks Betaflight turns back into the same setpoints. Betaflight's rate axes are ours (roll right, nose down,
    counter-clockwise positive), its yaw stick negated (rc.ActualRates' `negate`)."""

    roll: ActualRates
    pitch: ActualRates
    yaw: ActualRates
    throttle: ThrottleMap
    arm_aux_channel: int  # 1 = AUX1
    arm_us: int           # inside Betaflight's ARM range
    aux_channels: int = 4

    def channels(self, command: Sequence[float], armed: bool) -> list[int]:
        """ValueError for a command that is not 4 finite numbers: no frame comes from it."""
        if len(command) != 4 or not all(math.isfinite(float(x)) for x in command):
            raise ValueError(f"command {list(command)} is not 4 finite numbers")
        thrust, wx, wy, wz = (float(x) for x in command)
        aux = [CHANNEL_MIN] * max(self.aux_channels, self.arm_aux_channel)
        aux[self.arm_aux_channel - 1] = self.arm_us if armed else CHANNEL_MIN
        return [self.roll.channel_for(math.degrees(wx)), self.pitch.channel_for(math.degrees(wy)),
                self.throttle.channel_for(thrust) if armed else CHANNEL_MIN,
                self.yaw.channel_for(math.degrees(wz), negate=True), *aux]
