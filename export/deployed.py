"""An export directory as a policy for `netcatch eval` (and the tests): the deployed arithmetic in closed loop.

float exports run the JAX reference the C kernel equals bit for bit; int8 exports run the numpy twin of the
integer kernel (export/fixed_point.py) through jax.pure_callback, so the quantised policy flies the JAX
simulator exactly as it computes on the flight computer.
"""

from __future__ import annotations

import json
import typing
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from netcatch.export import exporter, fixed_point
from netcatch.params import Params


@jax.tree_util.register_pytree_node_class
class ExportedPolicy:
    """A pytree like ppo.ActorPolicy: a float export's weights are its leaves (arguments of the episode runners'
    programs, not constants compiled into them); an int8 export, computed on the host, is all structure."""

    def __init__(self, directory: Path, role: str, params: Params, arena_name: str) -> None:
        exporter.verify_export(directory)  # every file as exported, nothing missing or extra
        try:
            meta = json.loads((directory / "model.json").read_text())
        except (OSError, json.JSONDecodeError) as err:
            raise exporter.ExportError(f"{directory}: unreadable model.json ({err})") from None
        source = meta.get("source", {})
        if source.get("arena") != arena_name or source.get("role") != role:
            raise exporter.ExportError(f"{directory}: exported {source.get('role')} for the {source.get('arena')} "
                                       f"arena, not {role} in {arena_name}")
        self.name = f"{directory.name}:{meta['variant']}"
        self.params = params
        self.variant = meta["variant"]
        if self.variant == "int8":
            self.model = exporter.load_int8(directory)
        else:
            actor = exporter.load_float(directory)
            self.kernels = [jnp.asarray(k) for k in actor.kernels]
            self.biases = [jnp.asarray(b) for b in actor.biases]

    def tree_flatten(self) -> tuple[tuple[typing.Any, ...], typing.Any]:
        if self.variant == "int8":
            return (), self
        return (self.kernels, self.biases), (self.name, self.params)

    @classmethod
    def tree_unflatten(cls, aux: typing.Any, children: typing.Sequence[typing.Any]) -> ExportedPolicy:
        if not children:
            return aux
        policy = object.__new__(cls)
        (policy.name, policy.params), (policy.kernels, policy.biases) = aux, children
        policy.variant = "float"
        return policy

    def init(self, obs: jax.Array) -> jax.Array:
        return jnp.zeros((*obs.shape[:-1], 0), obs.dtype)

    def command(self, obs: jax.Array) -> jax.Array:
        """(..., 24) observations -> (..., 4) commands, as the exported C computes them."""
        from netcatch.training import quadrotor

        if self.variant == "int8":
            def twin(o: np.ndarray) -> np.ndarray:
                q16 = fixed_point.forward(self.model, fixed_point.obs_to_q16(np.asarray(o)))
                return (q16.astype(np.float64) / fixed_point.Q16).astype(np.float32)

            return jax.pure_callback(twin, jax.ShapeDtypeStruct((*obs.shape[:-1], 4), jnp.float32), obs,
                                     vmap_method="expand_dims")
        x = obs
        for k, b in zip(self.kernels[:-1], self.biases[:-1], strict=True):
            x = jax.nn.relu(jnp.dot(x, k) + b)
        mean = (jnp.dot(x, self.kernels[-1]) + self.biases[-1])[..., :4]
        return quadrotor.command_from_normalised(self.params, jnp.tanh(mean))

    def act(self, policy_state: jax.Array, obs: jax.Array, key: typing.Any) -> tuple[jax.Array, jax.Array]:
        from netcatch.training import quadrotor

        return policy_state, quadrotor.normalised_from_command(self.params, self.command(obs))
