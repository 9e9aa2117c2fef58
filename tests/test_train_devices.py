"""One- and two-device training runs agree (two XLA CPU devices in a subprocess)."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import numpy as np

from tests.conftest import REPO

SCRIPT = textwrap.dedent(
    """
    import sys, jax, numpy as np
    from netcatch import params as pm
    from netcatch.training import configs, train
    p = pm.load()
    base = configs.CONFIGS["smoke"]
    # No warm start: it runs before the state is placed on the devices, so it is not what is compared here.
    cfg = configs.TrainConfig(**{**base.__dict__, "eval_every_iterations": 10_000, "checkpoint_every_iterations": 100,
                          "imitation": None})
    state = train.train(cfg, "small", __import__("pathlib").Path(sys.argv[1]), False, 0, p, max_iterations=2,
                        show_progress=False)
    leaves = jax.tree_util.tree_leaves(state.params)
    if len(jax.devices()) > 1:
        assert len(state.obs.sharding.device_set) == len(jax.devices())
    np.savez(sys.argv[2], *[np.asarray(x) for x in leaves])
    print("devices", len(jax.devices()))
    """
)


def run(tmp_path, devices: int):
    # (the compilation cache conftest.py set: the one-device programs are the other training tests'; the flag that
    # sets the device count is not part of JAX's cache key)
    cache = {k: v for k, v in os.environ.items() if k.startswith("JAX_") and "CACHE" in k}
    env = {"XLA_FLAGS": f"--xla_force_host_platform_device_count={devices}", "JAX_PLATFORMS": "cpu",
           "PATH": "/usr/bin:/bin", **cache}
    out = tmp_path / f"params{devices}.npz"
    result = subprocess.run([sys.executable, "-c", SCRIPT, str(tmp_path / f"run{devices}"), str(out)],
                            capture_output=True, text=True, env=env, cwd=REPO, timeout=600)
    assert result.returncode == 0, result.stderr[-3000:]
    assert f"devices {devices}" in result.stdout
    data = np.load(out)
    return [data[k] for k in data.files]


def test_one_and_two_devices_agree(tmp_path):
    one, two = run(tmp_path, 1), run(tmp_path, 2)
    assert len(one) == len(two)
    # Same computation, partitioned: only the order of floating-point reductions may differ. Adam divides each
    # gradient by its own running magnitude, so for a unit whose gradient is near zero that rounding noise becomes
    # a step of order the learning rate: a handful of weights may move by up to about 1e-4 (one hidden unit's
    # input weights did). A partition that changed the data or dropped a device's gradients moves nearly every
    # weight (a different seed moves 99.97 % of them by more than the tolerance).
    off, total = 0, 0
    for a, b in zip(one, two, strict=True):
        assert a.shape == b.shape
        np.testing.assert_allclose(a, b, rtol=0.0, atol=1e-3)
        leaf_off = int(np.sum(~np.isclose(a, b, rtol=1e-4, atol=1e-5)))
        assert leaf_off <= max(1, a.size // 50), f"{leaf_off} of {a.size} weights of a {a.shape} leaf differ"
        off, total = off + leaf_off, total + a.size
    assert off <= total // 100, f"{off} of {total} weights differ between one and two devices"
