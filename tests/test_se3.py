"""The SE(3) controller closing the loop on the flight model (vehicle.md section 7)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from netcatch.training import quadrotor, se3


def closed_loop(params, state, refs, mode="position"):
    """Fly T steps; refs is a Reference with a leading time axis. Returns (states, commands) over T."""

    @jax.jit
    def run(state, refs):
        def body(s, ref):
            cmd = se3.command(params, s, ref, mode)
            s = quadrotor.step(params, s, cmd)
            return s, (s, cmd)

        return jax.lax.scan(body, state, refs)[1]

    return run(state, refs)


def constant_ref(steps, **kwargs):
    ref = se3.reference(**kwargs)
    return jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (steps, *x.shape)), ref)


def test_one_metre_step_settles_without_large_overshoot(params):
    for axis in range(3):
        target = np.zeros(3)
        target[axis] = 1.0
        start = quadrotor.make_state(params, position_m=[0.0, 0.0, 0.0])
        states, _ = closed_loop(params, start, constant_ref(400, position_m=target))
        pos = np.asarray(states.position_m)
        along = pos[:, axis]
        assert along.max() < 1.10, f"axis {axis}: overshoot {along.max() - 1:.3f} m"
        settled = np.linalg.norm(pos[300:] - target, axis=1).max()
        assert settled < 0.02, f"axis {axis}: not settled ({settled:.3f} m)"
        first = np.argmax(np.linalg.norm(pos - target, axis=1) < 0.1) * params.dt_env_s
        assert 0.3 < first < 2.5, f"axis {axis}: reached 10 cm at {first:.2f} s"


def test_tracks_a_circle(params):
    radius, omega, steps = 1.5, 1.5, 1000
    t = np.arange(1, steps + 1) * params.dt_env_s
    pos = np.stack([radius * np.cos(omega * t), radius * np.sin(omega * t), np.full_like(t, 2.0)], -1)
    vel = np.stack([-radius * omega * np.sin(omega * t), radius * omega * np.cos(omega * t), 0 * t], -1)
    acc = np.stack([-radius * omega**2 * np.cos(omega * t), -radius * omega**2 * np.sin(omega * t), 0 * t], -1)
    refs = se3.reference(position_m=pos, velocity_m_s=vel, accel_m_s2=acc, yaw_rad=np.zeros(steps))
    start = quadrotor.make_state(params, position_m=[radius, 0.0, 2.0], velocity_m_s=[0.0, radius * omega, 0.0])
    states, _ = closed_loop(params, start, refs)
    err = np.linalg.norm(np.asarray(states.position_m) - pos, axis=1)
    assert err[300:].max() < 0.15, err[300:].max()  # measured 0.105 m: 20 ms delay + k_R = 8 lag
    # Without feed-forward terms the error is much larger: the feed-forward is really used.
    refs_no_ff = se3.reference(position_m=pos, yaw_rad=np.zeros(steps))
    states, _ = closed_loop(params, start, refs_no_ff)
    err_no_ff = np.linalg.norm(np.asarray(states.position_m) - pos, axis=1)
    print("circle error with and without feed-forward", err[300:].max(), err_no_ff[300:].max())
    assert err_no_ff[300:].max() > 3 * err[300:].max()


def test_velocity_and_acceleration_modes(params):
    start = quadrotor.make_state(params, position_m=[0.0, 0.0, 5.0])
    states, _ = closed_loop(params, start, constant_ref(300, velocity_m_s=[2.0, -1.0, 0.5]), mode="velocity")
    np.testing.assert_allclose(np.asarray(states.velocity_m_s)[-1], [2.0, -1.0, 0.5], atol=0.05)
    states, _ = closed_loop(params, start, constant_ref(150, accel_m_s2=[3.0, 0.0, 1.0]), mode="acceleration")
    vel = np.asarray(states.velocity_m_s)
    accel = (vel[-1] - vel[-51]) / (50 * params.dt_env_s)
    # Drag at a few m/s costs a few percent; the direction and size of a_cmd are followed.
    np.testing.assert_allclose(accel, [3.0, 0.0, 1.0], atol=0.15)


def test_yaw_tracking(params):
    start = quadrotor.make_state(params, position_m=[0.0, 0.0, 2.0])
    states, _ = closed_loop(params, start, constant_ref(300, position_m=[0.0, 0.0, 2.0], yaw_rad=1.2))
    rot = np.asarray(quadrotor.quat_to_rotmat(states.quaternion_wxyz[-1]))
    assert np.arctan2(rot[1, 0], rot[0, 0]) == pytest.approx(1.2, abs=0.01)


def test_commands_stay_inside_the_action_box(params):
    n = 4096
    keys = jax.random.split(jax.random.PRNGKey(0), 6)
    q = jax.random.normal(keys[0], (n, 4))
    q = q / jnp.linalg.norm(q, axis=-1, keepdims=True)
    base = quadrotor.make_state(params)
    states = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (n, *x.shape)), base).replace(
        position_m=20 * jax.random.normal(keys[1], (n, 3)),
        velocity_m_s=10 * jax.random.normal(keys[2], (n, 3)),
        quaternion_wxyz=q,
        body_rate_rad_s=5 * jax.random.normal(keys[3], (n, 3)),
    )
    ref = se3.reference(position_m=20 * jax.random.normal(keys[4], (n, 3)),
                        yaw_rad=jax.random.uniform(keys[5], (n,), minval=-np.pi, maxval=np.pi),
                        yaw_rate_rad_s=jnp.full((n,), 10.0))
    low, high = quadrotor.action_low_high(params)
    for mode in se3.MODES:
        cmd = np.asarray(jax.jit(lambda s, r, m=mode: se3.command(params, s, r, m))(states, ref))
        assert np.isfinite(cmd).all()
        assert (cmd >= np.asarray(low) - 1e-6).all() and (cmd <= np.asarray(high) + 1e-6).all()
        assert np.isclose(cmd[:, 1:], np.asarray(high[1:])).any()  # the bounds are really active


def test_tilt_limit(params):
    limited = params.replace(se3__tilt_limit_enabled=True, se3__tilt_max_rad=0.3)
    start = quadrotor.make_state(params, position_m=[0.0, 0.0, 2.0])
    states, _ = closed_loop(limited, start, constant_ref(200, position_m=[5.0, 0.0, 2.0]))
    rot = np.asarray(quadrotor.quat_to_rotmat(states.quaternion_wxyz))
    tilt = np.arccos(np.clip(rot[:, 2, 2], -1, 1))
    assert tilt.max() < 0.3 * 1.3  # measured 0.378 rad: the attitude loop overshoots its reference briefly
    cruise = tilt[75:140]  # accelerating towards a target 5 m away: the limit is the binding constraint
    assert np.abs(cruise - 0.3).max() < 0.01
    states, _ = closed_loop(params, start, constant_ref(200, position_m=[5.0, 0.0, 2.0]))
    rot = np.asarray(quadrotor.quat_to_rotmat(states.quaternion_wxyz))
    assert np.arccos(np.clip(rot[:, 2, 2], -1, 1)).max() > 0.5  # unlimited tilts further


def test_unknown_mode_is_an_error(params):
    with pytest.raises(ValueError, match="unknown SE\\(3\\) mode"):
        se3.command(params, quadrotor.make_state(params), se3.reference(), "orbit")
