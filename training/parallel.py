"""Spreading a batch of environments over all local devices (CPU cores as XLA devices, GPUs).

The model is written on batched arrays, so sharding is placement only: the same jitted step runs
on one device or many. On CPU, XLA_FLAGS=--xla_force_host_platform_device_count=N gives N devices.
"""

from __future__ import annotations

import typing

import jax
from jax.sharding import Mesh, NamedSharding, PartitionSpec

BATCH_AXIS = "batch"


def batch_mesh(devices: typing.Sequence[jax.Device] | None = None) -> Mesh:
    return Mesh(list(devices or jax.local_devices()), (BATCH_AXIS,))


def shard_batch(tree: typing.Any, mesh: Mesh | None = None) -> typing.Any:
    """Place every leaf's leading (batch) axis across the mesh; replicate leaves it does not divide."""
    mesh = mesh or batch_mesh()
    n_devices = mesh.devices.size
    split = NamedSharding(mesh, PartitionSpec(BATCH_AXIS))
    replicated = NamedSharding(mesh, PartitionSpec())

    def place(leaf: jax.Array) -> jax.Array:
        divisible = leaf.ndim > 0 and leaf.shape[0] % n_devices == 0
        return jax.device_put(leaf, split if divisible else replicated)

    return jax.tree_util.tree_map(place, tree)


def replicate(tree: typing.Any, mesh: Mesh | None = None) -> typing.Any:
    """Place every leaf whole on every device of the mesh (parameters, optimiser state, keys)."""
    mesh = mesh or batch_mesh()
    return jax.device_put(tree, NamedSharding(mesh, PartitionSpec()))
