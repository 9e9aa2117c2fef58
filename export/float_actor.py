"""A trained checkpoint's actor as float32 numpy (`FloatActor`): the deployed part of the network that every
export is made from, its batch-1 `jax.jit` reference (what the float C kernel equals bit for bit), and the
observations it sees in evaluation rollouts (the int8 calibration's source). Below both the exporter and the
stored calibration sets (export/calibration.py), which read it.
"""

from __future__ import annotations

# JAX and the training modules are imported inside the functions that need them: exporter.py imports this module,
# and the ground station's processes check export folders through it at start-up without loading JAX.
import hashlib
import typing
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from netcatch import contracts
from netcatch import params as params_mod
from netcatch.codegen import params_fingerprint

FLT_MIN = np.float32(1.17549435e-38)


class ExportError(ValueError):
    """A checkpoint or export directory that cannot be used; the message names the problem."""


@dataclass(frozen=True)
class FloatActor:
    """The deployed part of an actor: MLP kernels (n_in, n_out) and biases, the mean head last (4 outputs)."""

    kernels: tuple[np.ndarray, ...]
    biases: tuple[np.ndarray, ...]
    hidden: tuple[int, ...]
    source: dict[str, typing.Any]  # checkpoint provenance


def flush_denormals(x: np.ndarray) -> np.ndarray:
    x = np.asarray(x, np.float32)
    return np.where(np.abs(x) < FLT_MIN, np.float32(0.0) * x, x).astype(np.float32)


def min_safe_input(weights: np.ndarray) -> np.float32:
    """nc_dense_f32.min_safe_input (firmware/policy/nc_policy.h) of a layer: 2^(-79 - e), e the binary exponent of
    its smallest nonzero weight, at least FLT_MIN."""
    nonzero = np.abs(weights[weights != 0]).astype(np.float32)
    if nonzero.size == 0:
        return FLT_MIN
    exponent = int(np.frexp(nonzero.min())[1]) - 1  # floor(log2 |w|)
    return np.float32(max(2.0 ** (-79 - exponent), float(FLT_MIN)))


def load_actor(checkpoint_path: Path, role: str, p: params_mod.Params) -> FloatActor:
    from netcatch.training import checkpoint, runs

    try:
        meta, cfg, state = runs.load_run(checkpoint_path, p)
    except (checkpoint.CheckpointError, OSError) as err:
        raise ExportError(str(err)) from None
    actor = state.params["actor"]["params"]
    index = 0 if role == "pursuer" else 1
    layers = [f"Dense_{i}" for i in range(len(cfg.ppo.hidden) + 1)]
    log_std = "log_std" if cfg.ppo.state_independent_log_std else f"Dense_{len(layers)}"  # training only
    if set(actor) != {*layers, log_std}:
        raise ExportError(f"{checkpoint_path}: actor layers {sorted(actor)} are not an MLP of "
                          f"{cfg.ppo.hidden} with a mean head and a log std")
    kernels = tuple(flush_denormals(np.asarray(actor[n]["kernel"])[index]) for n in layers)
    biases = tuple(flush_denormals(np.asarray(actor[n]["bias"])[index]) for n in layers)
    if kernels[0].shape[0] != contracts.OBS_SIZE or kernels[-1].shape[1] != contracts.CMD_SIZE:
        raise ExportError(f"{checkpoint_path}: actor maps {kernels[0].shape[0]} -> {kernels[-1].shape[1]} values, "
                          f"the firmware needs {contracts.OBS_SIZE} observations -> {contracts.CMD_SIZE} action means")
    source = {"checkpoint": checkpoint_path.name, "sha256": hashlib.sha256(checkpoint_path.read_bytes()).hexdigest(),
              "role": role, "arena": meta["arena"], "env_steps": meta["env_steps"], "config": meta["config"]["name"],
              "git_commit": meta["git_commit"], "jax_version": meta["jax_version"],
              "params_fingerprint": meta["params_fingerprint"], "export_params_fingerprint": params_fingerprint(p)}
    return FloatActor(kernels, biases, tuple(cfg.ppo.hidden), source)


def float_reference(actor: FloatActor, p: params_mod.Params) -> typing.Callable[[np.ndarray], np.ndarray]:
    """Batch-1 jax.jit of obs (24,) -> command (4,): the function the float kernel equals bit for bit."""
    import jax
    import jax.numpy as jnp

    from netcatch.training import quadrotor

    kernels = [jnp.asarray(k) for k in actor.kernels]
    biases = [jnp.asarray(b) for b in actor.biases]

    @jax.jit
    def command(obs: jax.Array) -> jax.Array:
        x = obs
        for k, b in zip(kernels[:-1], biases[:-1], strict=True):
            x = jax.nn.relu(jnp.dot(x, k) + b)
        mean = jnp.dot(x, kernels[-1]) + biases[-1]
        return quadrotor.command_from_normalised(p, jnp.tanh(mean))

    # Compiled ahead of time for one (24,) input: the same executable as a batch-1 jit call, without the
    # dispatch cost (100k regression inputs in seconds).
    compiled = command.lower(jax.ShapeDtypeStruct((24,), jnp.float32)).compile()
    return lambda obs: np.asarray(compiled(np.asarray(obs, np.float32)))


def calibration_observations(checkpoint_path: Path, role: str, p: params_mod.Params, arena: str,
                             episodes: int, seed: int) -> tuple[np.ndarray, dict[str, typing.Any]]:
    """Observations the float policy sees in evaluation rollouts against both heuristics of the other role."""
    from netcatch.training import evaluate, policies, runs

    learned = runs.LearnedPolicy(checkpoint_path, role, p, arena)
    opponents = policies.EVADER_HEURISTICS if role == "pursuer" else policies.PURSUER_HEURISTICS
    column = 0 if role == "pursuer" else 1
    chunks = []
    for i, name in enumerate(opponents):
        other = policies.HeuristicPolicy(name, p, p.arena(arena))
        pursuer, evader = (learned, other) if role == "pursuer" else (other, learned)
        obs, _, alive = evaluate.record_episodes(p, arena, pursuer, evader, episodes, seed + i)
        chunks.append(np.asarray(obs)[:, :, column][np.asarray(alive)])
    obs = np.concatenate(chunks).astype(np.float32)
    provenance = {"source": "evaluation rollouts of the float policy", "role": role, "arena": arena,
                  "opponents": list(opponents), "episodes_per_opponent": episodes, "seed": seed,
                  "samples": len(obs)}
    return obs, provenance
