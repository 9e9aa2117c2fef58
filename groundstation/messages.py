"""The ground station's LCM messages: types from groundstation/lcm/*.lcm (bindings generated into build/lcm by
`make lcm`, never committed), channel names, and the receive-side bookkeeping every process shares: malformed
messages are counted and dropped (never raised), sequence gaps are counted per channel.

LCM URLs: `udpm://239.255.76.67:7667?ttl=0` for sessions and integration tests (inside a private network
namespace with a 224.0.0.0/4 route on lo), `memq://` only within one process (unit tests).
"""

from __future__ import annotations

import functools
import importlib
import subprocess
import sys
import typing
from dataclasses import dataclass, field

from netcatch.layout import REPO

PYTHON_BINDINGS = REPO / "build" / "lcm" / "python"
SESSION_URL = "udpm://239.255.76.67:7667?ttl=0"

# Channel -> message type name (nclcm.<type>).
CHANNELS: dict[str, str] = {
    "NC_MOCAP": "mocap_frame_t",
    "NC_ESTIMATE": "state_estimate_t",
    "NC_EVADER": "evader_state_t",
    "NC_POLICY_IO": "policy_io_t",
    "NC_VEHICLE_TRUTH": "vehicle_truth_t",
    "NC_HEARTBEAT": "heartbeat_t",
    "NC_SUPERVISOR_STATE": "supervisor_state_t",
    "NC_SUPERVISOR_EVENT": "supervisor_event_t",
    "NC_EPISODE": "episode_reset_t",
    "NC_HOST_STALL": "host_stall_t",
    "NC_RC_FRAME": "rc_frame_t",
}
# Channels with messages only when something happened (a session on a machine that kept time has none).
ON_OCCASION = frozenset({"NC_HOST_STALL"})
# Channels of a session flown through Betaflight (`gs run --fc betaflight-sitl`) only.
ONLY_WITH_BETAFLIGHT = frozenset({"NC_RC_FRAME"})


# The package and each channel's type are looked up once per process (functools.cache): every message sent or
# received asks for its type, and finding the package again (a file check, sys.path, the import system) took
# 8.4 us a call.
@functools.cache
def types() -> typing.Any:
    """The generated `nclcm` package (built on first use if missing)."""
    if not (PYTHON_BINDINGS / "nclcm" / "__init__.py").exists():
        out = subprocess.run(["make", "-s", "lcm"], cwd=REPO, capture_output=True, text=True, timeout=300)
        if out.returncode != 0:
            raise RuntimeError(f"make lcm failed:\n{out.stdout}{out.stderr}")
    if str(PYTHON_BINDINGS) not in sys.path:
        sys.path.insert(0, str(PYTHON_BINDINGS))
    return importlib.import_module("nclcm")


@functools.cache
def message_type(channel: str) -> typing.Any:
    if channel not in CHANNELS:
        raise KeyError(f"unknown channel {channel!r}; known: {sorted(CHANNELS)}")
    return getattr(types(), CHANNELS[channel])


@dataclass
class ChannelStats:
    received: int = 0
    malformed: int = 0
    gaps: int = 0  # messages missing between consecutive seq numbers
    out_of_order: int = 0  # seq not above the last one (duplicates, reordering, a restarted publisher)
    last_seq: dict[str, int] = field(default_factory=dict)  # per source (heartbeats: per process)


@dataclass
class Receiver:
    """Decodes messages of known channels, counting malformed ones and sequence gaps instead of raising."""

    stats: dict[str, ChannelStats] = field(default_factory=dict)

    def decode(self, channel: str, data: bytes) -> typing.Any | None:
        st = self.stats.setdefault(channel, ChannelStats())
        try:
            msg = message_type(channel).decode(data)
        except Exception:
            # The generated decoders raise ValueError for a wrong fingerprint and struct.error / others for
            # truncated or garbage payloads: every one is a malformed message, counted and dropped.
            st.malformed += 1
            return None
        st.received += 1
        source = getattr(msg, "process", "")  # channels with several publishers name theirs
        last = st.last_seq.get(source)
        if last is not None:
            if msg.seq > last + 1:
                st.gaps += msg.seq - last - 1
            elif msg.seq <= last:
                st.out_of_order += 1
        st.last_seq[source] = msg.seq if last is None else max(msg.seq, last)
        return msg
