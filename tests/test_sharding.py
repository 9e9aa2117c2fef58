"""The batched model and task steps run sharded across several devices unchanged (4 XLA CPU devices)."""

from __future__ import annotations

import subprocess
import sys
import textwrap

from tests.conftest import REPO

SCRIPT = textwrap.dedent(
    """
    import jax, jax.numpy as jnp, numpy as np
    from netcatch import params as pm
    from netcatch.training import parallel, quadrotor
    assert len(jax.devices()) == 4, jax.devices()
    p = pm.load()
    n = 256
    base = quadrotor.make_state(p)
    states = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (n, *x.shape)), base)
    cmds = quadrotor.command_from_normalised(p, jax.random.uniform(jax.random.PRNGKey(0), (n, 4), minval=-1.0))
    step = jax.jit(lambda s, c: quadrotor.step(p, s, c))
    plain = step(states, cmds)
    sharded_in = parallel.shard_batch((states, cmds))
    sharded = step(*sharded_in)
    assert len(sharded.position_m.sharding.device_set) == 4
    assert sharded.position_m.addressable_shards[0].data.shape == (n // 4, 3)
    for a, b in zip(jax.tree_util.tree_leaves(plain), jax.tree_util.tree_leaves(sharded)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-6, atol=1e-7)
    from netcatch.training import task
    tstates, tobs = jax.vmap(lambda k: task.reset(p, "small", k))(jax.random.split(jax.random.PRNGKey(1), n))
    acts = jax.random.uniform(jax.random.PRNGKey(2), (n, 2, 4), minval=-1.0)
    tstep = jax.jit(jax.vmap(lambda s, a: task.step(p, "small", s, a)))
    plain_t, sharded_t = tstep(tstates, acts), tstep(*parallel.shard_batch((tstates, acts)))
    assert len(sharded_t.obs.sharding.device_set) == 4
    for a, b in zip(jax.tree_util.tree_leaves(plain_t), jax.tree_util.tree_leaves(sharded_t)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-6, atol=1e-7)
    print("sharded ok")
    """
)


def test_sharded_step_equals_single_device():
    env = {"XLA_FLAGS": "--xla_force_host_platform_device_count=4", "JAX_PLATFORMS": "cpu",
           "PATH": "/usr/bin:/bin"}
    result = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, env=env, cwd=REPO,
                            timeout=300)
    assert result.returncode == 0, result.stderr
    assert "sharded ok" in result.stdout
