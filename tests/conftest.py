"""Shared fixtures: the parameter file and jitted model helpers (float32 in this process).

Tests that need float64 run in a subprocess (x64 is process-wide in JAX).
"""

from __future__ import annotations

import functools
import os
import subprocess
import sys
from pathlib import Path

# Every train() call traces its programs anew, so the tests compile the same XLA programs many times; JAX's
# persistent cache (in build/, ignored: a clean checkout starts empty) turns the repeats into loads. Not shared
# between checkouts: the training programs' keys differ between clones at other paths or commits, so a shared
# cache would only grow. Set before JAX is imported; the CLI runs the tests start inherit it.
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", str(Path(__file__).resolve().parents[1] / "build" / "jax_cache"))
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES", "0")

import jax
import pytest

from netcatch import params as params_mod
from netcatch.training import quadrotor

REPO = Path(__file__).resolve().parents[1]
NETCATCH = [sys.executable, "-m", "netcatch"]


# Tests that judge real-time behaviour (sessions, the link's timing, Betaflight in real time, the machine's stalls,
# live multicast): `make test` runs them one at a time, at the ordinary CPU priority, beside the others, which it
# spreads over every CPU (pytest-xdist) at nice 19: the scheduler gives a real-time test the CPU whenever it is ready,
# so a JAX compile beside it cannot starve its processes, and the stalls that tests/realtime.py would blame on the
# machine are still the machine's.
SERIAL_FILES = frozenset({"test_betaflight.py", "test_bf_bridge.py", "test_can.py", "test_estimator.py",
                          "test_failsafe.py", "test_faults.py", "test_fc_link.py", "test_groundstation.py",
                          "test_lcm.py", "test_natnet.py", "test_replay.py", "test_stallmon.py"})


# The files that take longest (minutes of compiling and QEMU each; `pytest --durations`), handed out first so that
# the parallel pass's workers finish together instead of one starting the longest file as the other ends.
LONGEST_FIRST = ("test_ppo.py", "test_population.py", "test_export.py", "test_policies.py", "test_sil.py",
                 "test_train_devices.py")


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        if item.path.name in SERIAL_FILES:
            item.add_marker(pytest.mark.serial)
    rank = {name: k for k, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable: each file's order is kept


@pytest.fixture(scope="session")
def params() -> params_mod.Params:
    return params_mod.load()


@functools.cache
def jitted_step(p: params_mod.Params):
    return jax.jit(lambda s, c: quadrotor.step(p, s, c))


@functools.cache
def jitted_step_inner(p: params_mod.Params):
    return jax.jit(lambda s, c: quadrotor.step_inner(p, s, c))


def run_steps(p: params_mod.Params, state, commands):
    """Scan `quadrotor.step` over commands (T, ..., 4); returns (final state, states stacked over T)."""

    @jax.jit
    def run(state, commands):
        def body(s, c):
            s = quadrotor.step(p, s, c)
            return s, s

        return jax.lax.scan(body, state, commands)

    return run(state, commands)


def run_cli(*args: str, env: dict[str, str] | None = None, cwd: Path | None = None) -> subprocess.CompletedProcess:
    full_env = {**os.environ, **(env or {})}
    return subprocess.run([*NETCATCH, *args], capture_output=True, text=True, env=full_env, cwd=cwd or REPO,
                          timeout=600)
