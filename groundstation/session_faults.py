"""Fault injection in a session (`netcatch gs run --inject FAULT@T`): which process each fault reaches with which
signal, which processes the launcher restarts, and when each injection is due."""

from __future__ import annotations

import signal

import numpy as np

FAULTS = {"mocap-dropout": ("mocap", signal.SIGUSR2), "link-drop": ("fc_link", signal.SIGUSR2),
          "kill-evader": ("evader", signal.SIGKILL), "kill-estimator": ("estimator", signal.SIGKILL),
          "kill-firmware": ("firmware", signal.SIGKILL), "kill-fc-link": ("fc_link", signal.SIGKILL),
          "kill-switch": ("supervisor", signal.SIGUSR1)}
# Restarted by the launcher when they die (they hold no link state); any other death ends the session after the
# supervisor has landed the episode.
RESTARTABLE = ("mocap", "estimator", "evader", "natnet_sim", "stallmon")

MAX_RESTARTS = 100



def parse_injections(specs: list[str]) -> list[tuple[str, float, float]]:
    """(fault, lo, hi) per --inject: FAULT@T (lo = hi = T) or FAULT@LO-HI (T drawn in [LO, HI] per episode)."""
    out = []
    for spec in specs:
        fault, _, at = spec.partition("@")
        lo_text, dash, hi_text = at.partition("-")
        try:
            lo = float(lo_text)
            hi = float(hi_text) if dash else lo
        except ValueError:
            lo = hi = -1.0
        if fault not in FAULTS or not (0.0 <= lo <= hi < float("inf")):
            raise ValueError(f"--inject {spec!r}: expected FAULT@SECONDS or FAULT@LO-HI (seconds, 0 <= LO <= HI) "
                             f"with FAULT one of {', '.join(FAULTS)}")
        out.append((fault, lo, hi))
    return out


class FaultSchedule:
    """When the --inject faults fire. Each injection's time in an episode is drawn once, from `seed`, when that
    episode first runs; without `every_episode` each fires once, in an episode of its own, in the order given."""

    def __init__(self, specs: list[str], seed: int, every_episode: bool) -> None:
        self.injections = parse_injections(specs)
        self.every_episode = every_episode
        self.rng = np.random.default_rng(seed)
        self.draws: dict[tuple[int, int], float] = {}  # (injection, episode) -> its time in that episode
        self.done: set[tuple[int, int]] = set()

    def due(self, episode: int, episode_time_s: float) -> list[str]:
        """The faults to inject now, `episode_time_s` into running episode `episode`; each is returned once."""
        fired = []
        for k, (fault, lo, hi) in enumerate(self.injections):
            if (k, episode) not in self.draws:  # drawn once: the times do not depend on how often this is asked
                self.draws[k, episode] = float(self.rng.uniform(lo, hi))
            at = self.draws[k, episode]
            if episode_time_s < at or (k, episode) in self.done:
                continue
            if not self.every_episode and (
                    any(i == k for i, _ in self.done)
                    or (k > 0 and not any(i == k - 1 and e < episode for i, e in self.done))):
                continue
            self.done.add((k, episode))
            fired.append(fault)
        return fired
