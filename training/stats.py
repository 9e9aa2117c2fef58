"""The statistics of seeded episodes, numpy only (no JAX): rates with 95 % Wilson intervals and the time to catch,
from each episode's done code (training/evaluate.py runs the episodes; sim_c/sil.py and the population use these
on theirs)."""

from __future__ import annotations

import math
import typing

import numpy as np

from netcatch import contracts

WILSON_Z_95 = 1.959963984540054


def wilson_interval(successes: int, n: int, z: float = WILSON_Z_95) -> tuple[float, float]:
    """95 % Wilson score interval of a binomial rate (sane at 0 % and 100 %, unlike the normal one)."""
    if n == 0:
        return (0.0, 1.0)
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return (max(0.0, centre - half), min(1.0, centre + half))


def summarise(reasons: np.ndarray, steps: np.ndarray, dt_env_s: float, episode_s: float) -> dict[str, typing.Any]:
    """Rates with 95 % intervals and time-to-catch statistics from per-episode outcomes (done codes, the index of
    contracts.DONE_REASONS)."""
    n = len(reasons)
    counts = {name: int(np.sum(reasons == i)) for i, name in enumerate(contracts.DONE_REASONS)}
    if counts["running"]:
        raise ValueError(f"{counts['running']} episodes did not end")
    groups = {
        "catch": counts["catch"],
        "evade": counts["timeout"] + counts["pursuer_crash"],
        "timeout": counts["timeout"],
        "pursuer_crash": counts["pursuer_crash"],
        "evader_crash": counts["evader_crash"],
        "double_crash": counts["double_crash"],
    }
    out: dict[str, typing.Any] = {"episodes": n}
    for name, k in groups.items():
        out[f"{name}_rate"] = k / n if n else 0.0
        out[f"{name}_rate_ci95"] = list(wilson_interval(k, n))
    caught = reasons == contracts.DONE_REASONS.index("catch")
    ttc = np.where(caught, steps * dt_env_s, episode_s)  # right-censored at the episode length
    out["ttc_censored_mean_s"] = float(ttc.mean()) if n else None
    out["ttc_censored_std_s"] = float(ttc.std()) if n else None
    out["ttc_catches_mean_s"] = float(ttc[caught].mean()) if caught.any() else None
    out["ttc_catches_std_s"] = float(ttc[caught].std()) if caught.any() else None
    out["counts"] = counts
    out["catch_times_s"] = [float(x) for x in ttc[caught]]
    return out
