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
