"""The machine a benchmark or a recorded artifact ran on, from /proc/cpuinfo (the first processor's entry)."""

from __future__ import annotations

import platform
from dataclasses import dataclass, field
from pathlib import Path


@dataclass(frozen=True)
class CpuInfo:
    name: str
    mhz: float | None
    flags: frozenset[str] = field(default_factory=frozenset)


def cpu_info() -> CpuInfo:
    """Model name, clock and flags; the platform's processor name where /proc/cpuinfo is not there."""
    name, mhz, flags = None, None, frozenset()
    try:
        lines = Path("/proc/cpuinfo").read_text().splitlines()
    except OSError:
        lines = []
    for line in lines:
        key, _, value = line.partition(":")
        key = key.strip()
        if key == "model name" and name is None:
            name = value.strip()
        elif key == "cpu MHz" and mhz is None:
            try:
                mhz = float(value)
            except ValueError:
                pass
        elif key == "flags" and not flags:
            flags = frozenset(value.split())
    return CpuInfo(name or platform.processor() or platform.machine() or "unknown", mhz, flags)


def cpu_name() -> str:
    return cpu_info().name
