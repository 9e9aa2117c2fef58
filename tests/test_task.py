"""The pursuit-evasion task (interception.md sections 1-4) on constructed states."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from netcatch.training import quadrotor, task

R_SMALL = 0.25


def two_drones(params, p_pursuer, p_evader, v_pursuer=(0, 0, 0), v_evader=(0, 0, 0), yaw=(0.0, 0.0)):
    single = quadrotor.make_state(params)
    drones = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (2, *x.shape)), single)
    drones = drones.replace(
        position_m=jnp.asarray([p_pursuer, p_evader], jnp.float32),
        velocity_m_s=jnp.asarray([v_pursuer, v_evader], jnp.float32),
        quaternion_wxyz=quadrotor.quat_from_yaw(jnp.asarray(yaw, jnp.float32)),
    )
    return task.TaskState(drones=drones, step_count=jnp.zeros((), jnp.int32))


def hover_actions(params):
    return jnp.broadcast_to(quadrotor.normalised_from_command(params, quadrotor.hover_command(params)), (2, 4))


def step(params, state, actions=None, arena="small"):
    return jax.jit(lambda s, a: task.step(params, arena, s, a))(state, hover_actions(params) if actions is None
                                                              else actions)


@pytest.mark.parametrize(
    ("point", "expected"),
    [
        ((R_SMALL, 0.0, 0.0), 0.0),  # disc centre
        ((R_SMALL + 0.05, 0.0, 0.1), 0.05),  # in front of the disc
        ((R_SMALL - 0.05, 0.1, 0.0), 0.05),  # behind: both faces catch
        ((R_SMALL, 0.0, R_SMALL), 0.0),  # on the rim
        ((R_SMALL, 0.0, R_SMALL + 0.1), 0.1),  # outside the rim, in the plane
        ((R_SMALL + 0.3, R_SMALL + 0.4, 0.0), 0.5),  # outside and in front: 3-4-5
    ],
)
def test_point_to_net_distance(point, expected):
    d = task.point_to_net_distance(jnp.asarray(point, jnp.float32), R_SMALL)
    assert float(d) == pytest.approx(expected, abs=1e-6)


def test_swept_distance_finds_the_crossing():
    start, end = jnp.asarray([R_SMALL + 0.3, 0.1, 0.0]), jnp.asarray([R_SMALL - 0.3, 0.1, 0.0])
    assert float(task.swept_net_distance(start, end, R_SMALL)) == pytest.approx(0.0, abs=1e-6)
    assert float(task.point_to_net_distance(start, R_SMALL)) == pytest.approx(0.3, abs=1e-6)
    # A segment passing beside the rim: closest approach 0.2 m from the rim.
    start, end = jnp.asarray([R_SMALL + 0.3, 0.0, R_SMALL + 0.2]), jnp.asarray([R_SMALL - 0.3, 0.0, R_SMALL + 0.2])
    assert float(task.swept_net_distance(start, end, R_SMALL)) == pytest.approx(0.2, abs=1e-5)


def test_fast_pass_through_the_net_is_a_catch(params):
    # 10 m/s through the net plane within one step, with d_cap so small that both ends miss.
    tight = params.replace(task__capture_distance_m=0.02)
    state = two_drones(tight, (0.0, 0.0, 2.0), (R_SMALL + 0.06, 0.05, 2.0), v_evader=(-10.0, 0.0, 0.0))
    result = step(tight, state)
    q_end = np.asarray(task.evader_in_pursuer_frame(result.state.drones))
    assert abs(q_end[0] - R_SMALL) > 0.02  # the end point alone would not catch
    assert bool(result.done) and int(result.reason) == task.CATCH
    assert float(result.reward_terms["catch"][0]) == 10.0 and float(result.reward_terms["catch"][1]) == -10.0


def test_near_miss_is_not_a_catch(params):
    tight = params.replace(task__capture_distance_m=0.02)
    state = two_drones(tight, (0.0, 0.0, 2.0), (R_SMALL + 0.06, R_SMALL + 0.05, 2.0), v_evader=(-10.0, 0.0, 0.0))
    result = step(tight, state)
    assert not bool(result.done) and int(result.reason) == task.RUNNING
    assert float(result.net_distance_m) == pytest.approx(0.05, abs=2e-3)


@pytest.mark.parametrize(
    "position",
    [(3.95, 0.0, 2.0), (-3.95, 0.0, 2.0), (0.0, 3.95, 2.0), (0.0, -3.95, 2.0), (0.0, 0.0, 4.95), (0.0, 0.0, 0.05)],
)
def test_every_wall_ceiling_and_ground_crashes(params, position):
    state = two_drones(params, position, (1.0, 1.0, 2.5))
    result = step(params, state)
    assert int(result.reason) == task.PURSUER_CRASH and bool(result.done)
    assert float(result.reward_terms["crash"][0]) == -30.0 and float(result.reward_terms["crash"][1]) == 0.0
    state = two_drones(params, (1.0, 1.0, 2.5), position)
    assert int(step(params, state).reason) == task.EVADER_CRASH


def test_two_crashes_in_one_step_are_a_double_crash(params):
    state = two_drones(params, (3.95, 0.0, 2.0), (0.0, 0.0, 0.05))
    result = step(params, state)
    assert int(result.reason) == task.DOUBLE_CRASH
    np.testing.assert_allclose(result.reward_terms["crash"], [-30.0, -30.0])


def test_non_finite_state_is_a_crash(params):
    state = two_drones(params, (0.0, 0.0, 2.0), (1.0, 1.0, 2.5))
    state = state.replace(drones=state.drones.replace(
        velocity_m_s=state.drones.velocity_m_s.at[1, 0].set(jnp.nan)))
    assert int(step(params, state).reason) == task.EVADER_CRASH


def test_contact_costs_both_and_does_not_end_the_episode(params):
    state = two_drones(params, (0.0, 0.0, 2.0), (-0.15, 0.0, 2.0))  # behind the pursuer, bodies touching
    result = step(params, state)
    assert not bool(result.done)
    np.testing.assert_allclose(result.reward_terms["contact"], [-0.1, -0.1])


def test_reward_terms_against_hand_computed_values(params):
    state = two_drones(params, (0.0, 0.0, 2.5), (2.0, 1.0, 2.5))
    rate_cmd = jnp.asarray([params.sim.gravity_m_s2, 3.0, -4.0, 0.0])  # |w_cmd| = 5 rad/s
    actions = jnp.stack([quadrotor.normalised_from_command(params, rate_cmd), hover_actions(params)[1]])
    result = step(params, state, actions)
    after = result.state.drones
    dist = np.linalg.norm(np.asarray(after.position_m[1]) - np.asarray(task.net_centre(after, params.arena_small)))
    assert dist == pytest.approx(np.hypot(2.0 - R_SMALL, 1.0), abs=1e-3)
    np.testing.assert_allclose(result.reward_terms["distance"], [-0.001 * dist, 0.001 * dist], rtol=1e-5)
    np.testing.assert_allclose(result.reward_terms["command"], [-2e-4 * 5.0, 0.0], atol=1e-7, rtol=1e-4)
    # The evader sits 1 m inside the +y zone face and 2 m inside the others: no boundary penalty.
    np.testing.assert_allclose(result.reward_terms["boundary"], [0.0, 0.0])
    assert set(result.reward_terms) == set(task.REWARD_TERMS)
    total = sum(np.asarray(v) for v in result.reward_terms.values())
    np.testing.assert_allclose(result.reward, total, rtol=1e-6)


def test_boundary_penalty_zero_inside_threshold_growing_outside(params):
    # The spec's shape with its original DEFAULTs, where the numbers are easy to check by hand.
    p = params.replace(reward__boundary_threshold_m=0.5, reward__boundary_scale_m=0.25,
                       reward__boundary_exponent_max=5.0)
    arena = p.arena_small  # zone: |x|, |y| <= 3, z in [0.5, 4.5]
    def phi(x):
        return float(task.boundary_penalty(p, arena, jnp.asarray([x, 0.0, 2.5])))
    assert phi(0.0) == 0.0 and phi(2.49) == 0.0
    assert phi(2.75) == pytest.approx(np.exp(1.0) - 1.0, rel=1e-5)  # d = 0.25: exp((0.5 - 0.25) / 0.25) - 1
    assert phi(3.0) == pytest.approx(np.exp(2.0) - 1.0, rel=1e-5)  # on the face
    assert phi(3.2) > phi(3.0) > phi(2.75) > phi(2.6) > 0.0  # keeps growing outside
    assert phi(10.0) == pytest.approx(np.exp(5.0) - 1.0, rel=1e-5)  # exponent clipped at 5


def test_shipped_boundary_penalty_never_makes_crashing_pay(params):
    """Staying outside the zone forever must cost less than a crash (the evader crashed itself at 147/step)."""
    from netcatch.training import configs

    arena = params.arena_small
    phi_max = float(task.boundary_penalty(params, arena, jnp.asarray([100.0, 0.0, 2.5])))
    gamma = max(c.ppo.gamma for c in configs.CONFIGS.values())
    assert params.reward.boundary * phi_max / (1.0 - gamma) < params.reward.crash
    assert phi_max > 0.0


def test_observation_layout_and_normalisation(params):
    arena = params.arena_small
    state = two_drones(params, (1.0, -2.0, 1.5), (3.0, 2.0, 2.5), v_pursuer=(4.0, 0.0, -2.0),
                       v_evader=(0.0, 2.0, 0.0), yaw=(np.pi / 2, 0.0))
    obs = np.asarray(task.observe(params, arena, state.drones))
    assert obs.shape == (2, task.OBS_SIZE)
    p = obs[0]
    np.testing.assert_allclose(p[0:3], [1.0, 0.0, -0.5], atol=1e-6)  # v / k_v, k_v = 4
    np.testing.assert_allclose(p[3:12].reshape(3, 3), [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-6)  # yaw 90
    np.testing.assert_allclose(p[12:15], np.array([2.0, 4.0, 1.0]) / 8.0, atol=1e-6)  # (p_E - p_P) / k_p
    np.testing.assert_allclose(p[15:18], np.array([-4.0, 2.0, 2.0]) / 4.0, atol=1e-6)  # (v_E - v_P) / k_v
    np.testing.assert_allclose(p[18:24], np.array([3.0, 5.0, 6.0, 2.0, 3.5, 1.5]) / 8.0, atol=1e-6)
    np.testing.assert_allclose(obs[1, 12:15], -p[12:15], atol=1e-6)  # the evader sees the pursuer
    # Values are clipped to the documented range.
    fast = two_drones(params, (0.0, 0.0, 2.0), (1.0, 1.0, 2.0), v_pursuer=(100.0, 0.0, 0.0))
    assert np.asarray(task.observe(params, arena, fast.drones)).max() == params.task.observation_clip
    critic = np.asarray(task.critic_inputs(params, arena, state.drones, jnp.asarray([[0.1] * 4, [-0.2] * 4])))
    assert critic.shape == (2, task.CRITIC_SIZE)
    np.testing.assert_allclose(critic[0, :30], critic[1, :30])
    np.testing.assert_allclose(critic[0, 30:], [-0.2] * 4, rtol=1e-6)  # the pursuer's critic sees the evader's action
    np.testing.assert_allclose(critic[1, 30:], [0.1] * 4, rtol=1e-6)


@pytest.mark.parametrize("arena_name", ["small", "large"])
def test_reset_obeys_the_spawn_rules(params, arena_name):
    arena = params.arena(arena_name)
    keys = jax.random.split(jax.random.PRNGKey(0), 2000)
    states, obs = jax.vmap(lambda k: task.reset(params, arena_name, k))(keys)
    p = np.asarray(states.drones.position_m)
    half, m = arena.size_xy_m / 2, params.task.pursuer_spawn_margin_m
    assert (np.abs(p[:, 0, :2]) <= half - m).all() and (p[:, 0, 2] >= m).all()
    assert (p[:, 0, 2] <= arena.height_m - m).all()
    zone = arena.evader_zone_xy_m / 2
    assert (np.abs(p[:, 1, :2]) <= zone).all()
    assert (np.abs(p[:, 1, 2] - arena.height_m / 2) <= arena.evader_zone_height_m / 2).all()
    assert (np.linalg.norm(p[:, 0] - p[:, 1], axis=1) >= arena.min_spawn_separation_m).all()
    np.testing.assert_array_equal(states.drones.velocity_m_s, 0.0)
    rot = np.asarray(quadrotor.quat_to_rotmat(states.drones.quaternion_wxyz))
    np.testing.assert_allclose(rot[..., 2, 2], 1.0, atol=1e-6)  # level
    yaw = np.arctan2(rot[..., 1, 0], rot[..., 0, 0])
    assert yaw.min() < -3.0 and yaw.max() > 3.0  # random yaw over the full circle
    assert obs.shape == (2000, 2, task.OBS_SIZE)


def test_timeout_after_the_episode_length(params):
    state = two_drones(params, (0.0, 0.0, 2.0), (2.0, 2.0, 2.5))
    state = state.replace(step_count=jnp.asarray(params.episode_steps - 1, jnp.int32))
    result = step(params, state)
    assert int(result.reason) == task.TIMEOUT and bool(result.done)


def test_autoreset_starts_a_new_episode_when_done(params):
    state = two_drones(params, (3.95, 0.0, 2.0), (1.0, 1.0, 2.5))  # crashes on this step
    f = jax.jit(lambda s, a, k: task.step_autoreset(params, "small", s, a, k))
    result = f(state, hover_actions(params), jax.random.PRNGKey(4))
    assert bool(result.done) and float(result.reward_terms["crash"][0]) == -30.0
    assert int(result.state.step_count) == 0
    fresh, fresh_obs = task.reset(params, "small", jax.random.PRNGKey(4))
    np.testing.assert_allclose(result.state.drones.position_m, fresh.drones.position_m)
    np.testing.assert_allclose(result.obs, fresh_obs)
    running = two_drones(params, (0.0, 0.0, 2.0), (2.0, 2.0, 2.5))
    result = f(running, hover_actions(params), jax.random.PRNGKey(4))
    assert not bool(result.done) and int(result.state.step_count) == 1
