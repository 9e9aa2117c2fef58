"""The machine a benchmark or a recorded artifact ran on, from /proc/cpuinfo (the first processor's entry)."""

from __future__ import annotations

import os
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


def cpu_jiffies() -> tuple[int, int] | None:
    """(steal, total) clock ticks of all CPUs since boot, from /proc/stat; None where it is not there. Steal is the
    time a hypervisor ran something else while this machine's virtual CPUs had work."""
    try:
        fields = Path("/proc/stat").read_text().splitlines()[0].split()
    except (OSError, IndexError):
        return None
    if len(fields) < 9 or fields[0] != "cpu":
        return None
    ticks = [int(x) for x in fields[1:9]]  # user nice system idle iowait irq softirq steal (guest is in user)
    return ticks[7], sum(ticks)


def steal_percent(before: tuple[int, int] | None, after: tuple[int, int] | None) -> float | None:
    """The share of CPU time the hypervisor took between two cpu_jiffies() readings."""
    if before is None or after is None or after[1] <= before[1]:
        return None
    return round(100.0 * (after[0] - before[0]) / (after[1] - before[1]), 2)


def process_cpu_seconds(pid: int) -> float | None:
    """User + system CPU time of a process (/proc/PID/stat), or None once it is gone."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")  # utime + stime
