"""The JAX flight model against hand-derived values (vehicle.md sections 1-6 and 8)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from netcatch import params as params_mod
from netcatch.training import quadrotor
from tests.conftest import jitted_step, jitted_step_inner, run_steps


def hold(command, steps: int) -> jax.Array:
    return jnp.broadcast_to(jnp.asarray(command, jnp.float32), (steps, 4))


def no_delay(p):
    return quadrotor.nominal_plant(p, delay_s=0.0)


def test_hover_holds_within_1mm_over_10s(params):
    state = quadrotor.make_state(params, position_m=[0.0, 0.0, 2.0], plant=no_delay(params))
    _, traj = run_steps(params, state, hold(quadrotor.hover_command(params), 1000))
    drift = np.abs(np.asarray(traj.position_m) - np.array([0.0, 0.0, 2.0])).max()
    assert drift < 1e-3


def test_free_fall_is_exact_without_thrust_or_drag(params):
    # Plant with no rotor thrust and no drag: explicit Euler gives v = -g n dt, p = -g dt^2 n (n - 1) / 2.
    plant = no_delay(params).replace(thrust_coeff_n_per_rad_s2=jnp.zeros((), jnp.float32),
                                     drag_coeff_n_s2_per_m2=jnp.zeros(3, jnp.float32))
    state = quadrotor.make_state(params, position_m=[0.0, 0.0, 100.0], plant=plant)
    final, _ = run_steps(params, state, hold(quadrotor.hover_command(params), 100))
    n, dt, g = 1000, params.sim.dt_inner_s, params.sim.gravity_m_s2
    np.testing.assert_allclose(final.velocity_m_s, [0.0, 0.0, -g * n * dt], rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(final.position_m[2], 100.0 - g * dt * dt * n * (n - 1) / 2, rtol=1e-5)


def test_maximum_thrust_acceleration_is_thrust_to_weight(params):
    plant = no_delay(params).replace(drag_coeff_n_s2_per_m2=jnp.zeros(3, jnp.float32))
    state = quadrotor.make_state(params, plant=plant)
    full = [params.action.thrust_mass_normalised_max_m_s2, 0.0, 0.0, 0.0]
    _, traj = run_steps(params, state, hold(full, 60))
    vz = np.asarray(traj.velocity_m_s)[:, 2]
    accel = (vz[59] - vz[39]) / (20 * params.dt_env_s)  # motors settled after 0.4 s (12 tau)
    g = params.sim.gravity_m_s2
    assert accel == pytest.approx(params.thrust_to_weight * g - g, rel=1e-3)
    assert accel == pytest.approx(4 * 3.5 / 0.2 - 9.81, rel=1e-3)


def test_quadratic_drag_terminal_velocity(params):
    # Minimum thrust command: rotors at W_min, falling level; m g - 4 k_f W_min^2 = k_z v^2.
    state = quadrotor.make_state(params, position_m=[0.0, 0.0, 1000.0], plant=no_delay(params))
    low = [params.action.thrust_mass_normalised_min_m_s2, 0.0, 0.0, 0.0]
    final, _ = run_steps(params, state, hold(low, 2000))
    v = params.vehicle
    k_z = 0.5 * v.air_density_kg_m3 * v.drag_coeff * v.drag_ref_area_m2[2]
    weight = v.mass_kg * params.sim.gravity_m_s2
    terminal = np.sqrt((weight - 4 * params.thrust_min_per_rotor_n) / k_z)
    assert float(final.velocity_m_s[2]) == pytest.approx(-terminal, rel=1e-4)
    assert terminal == pytest.approx(17.65, abs=0.01)


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_drag_deceleration_per_body_axis(params, axis):
    # Zero thrust, level: the first inner step's acceleration is gravity plus -k v|v| / m on one axis.
    plant = no_delay(params).replace(thrust_coeff_n_per_rad_s2=jnp.zeros((), jnp.float32))
    velocity = np.zeros(3)
    velocity[axis] = -8.0
    state = quadrotor.make_state(params, velocity_m_s=velocity, plant=plant)
    after = quadrotor.physics_step(params, state, quadrotor.hover_command(params))
    accel = (np.asarray(after.velocity_m_s) - velocity) / params.sim.dt_inner_s
    v = params.vehicle
    k = 0.5 * v.air_density_kg_m3 * v.drag_coeff * v.drag_ref_area_m2[axis]
    expected = np.array([0.0, 0.0, -params.sim.gravity_m_s2])
    expected[axis] += k * 64.0 / v.mass_kg
    np.testing.assert_allclose(accel, expected, rtol=1e-4, atol=1e-4)


def test_roll_rate_step_response(params):
    # vehicle.md section 4: a 5 rad/s roll-rate step reaches 90 % in about 0.1 s, about 9 % overshoot.
    state = quadrotor.make_state(params, plant=no_delay(params))
    step = jitted_step_inner(params)
    cmd = jnp.asarray([params.sim.gravity_m_s2, 5.0, 0.0, 0.0], jnp.float32)
    rates = []
    for _ in range(300):
        state = step(state, cmd)
        rates.append(float(state.body_rate_rad_s[0]))
    rates = np.asarray(rates)
    t90 = (np.argmax(rates >= 4.5) + 1) * params.sim.dt_inner_s
    overshoot = rates.max() / 5.0 - 1.0
    assert 0.085 <= t90 <= 0.115, t90
    assert 0.07 <= overshoot <= 0.11, overshoot
    assert abs(rates[-1] - 5.0) < 0.1  # settles back towards the command


def test_frame_conventions(params):
    p, g = params, params.sim.gravity_m_s2
    start = quadrotor.make_state(p, plant=no_delay(p))
    step = jitted_step(p)

    def fly(cmd, steps=30):
        s = start
        for _ in range(steps):
            s = step(s, jnp.asarray(cmd, jnp.float32))
        return s, np.asarray(quadrotor.quat_to_rotmat(s.quaternion_wxyz))

    # Positive roll rate (about body x, forward) rolls right: body y (left) tips up, drift to -y.
    s, rot = fly([g, 2.0, 0.0, 0.0])
    assert rot[2, 1] > 0.1 and float(s.velocity_m_s[1]) < -0.05
    # Positive pitch rate (about body y, left) tips the nose down: thrust tilts forward, drift to +x.
    s, rot = fly([g, 0.0, 2.0, 0.0])
    assert rot[2, 0] < -0.1 and float(s.velocity_m_s[0]) > 0.05
    # Positive yaw rate turns counter-clockwise seen from above: body x swings towards world +y.
    s, rot = fly([g, 0.0, 0.0, 2.0])
    assert rot[1, 0] > 0.1
    # Positive thrust above hover climbs, below it sinks.
    s, _ = fly([g + 3.0, 0.0, 0.0, 0.0])
    assert float(s.velocity_m_s[2]) > 0.3
    s, _ = fly([g - 3.0, 0.0, 0.0, 0.0])
    assert float(s.velocity_m_s[2]) < -0.3


@pytest.mark.parametrize("delay_ms", [0, 10, 20, 25])
def test_command_delay_is_exact(params, delay_ms):
    plant = quadrotor.nominal_plant(params, delay_s=delay_ms * 1e-3)
    assert int(plant.delay_steps) == delay_ms
    step = jitted_step_inner(params)
    hover = quadrotor.hover_command(params)
    climb = jnp.asarray([params.sim.gravity_m_s2 + 5.0, 0.0, 0.0, 0.0], jnp.float32)
    issue_at = 7
    a = b = quadrotor.make_state(params, plant=plant)
    first_change = None
    for j in range(issue_at + 40):
        a = step(a, hover)
        b = step(b, climb if j >= issue_at else hover)
        if first_change is None and not np.array_equal(a.motor_speed_rad_s, b.motor_speed_rad_s):
            first_change = j
    # The command issued at inner step j acts first at inner step j + D (its motors move then).
    assert first_change == issue_at + delay_ms


def test_delay_line_buffer_starts_at_hover(params):
    state = quadrotor.make_state(params)
    assert state.command_history.shape == (params.max_command_delay_steps, 4)
    np.testing.assert_array_equal(state.command_history, np.tile(quadrotor.hover_command(params), (40, 1)))


@pytest.mark.parametrize("delay_ms", [0, 20, 25])
def test_env_step_equals_ten_inner_steps(params, delay_ms):
    plant = quadrotor.nominal_plant(params, delay_s=delay_ms * 1e-3)
    key = jax.random.PRNGKey(3)
    cmds = quadrotor.hover_command(params) + jax.random.normal(key, (12, 4)) * jnp.asarray([4.0, 3.0, 3.0, 2.0])
    s_env = s_inner = quadrotor.make_state(params, plant=plant)
    env, inner = jitted_step(params), jitted_step_inner(params)
    for cmd in cmds:
        s_env = env(s_env, cmd)
        for _ in range(10):
            s_inner = inner(s_inner, cmd)
    for a, b in zip(jax.tree_util.tree_leaves(s_env), jax.tree_util.tree_leaves(s_inner), strict=True):
        np.testing.assert_allclose(a, b, rtol=2e-6, atol=1e-6)


def aggressive_commands(params, key, steps, shape=()):
    """Uniform over the whole action box, a new command every 10 ms."""
    u = jax.random.uniform(key, (steps, *shape, 4), minval=-1.0, maxval=1.0)
    return quadrotor.command_from_normalised(params, u)


def test_attitude_stays_orthonormal_under_aggressive_commands(params):
    state = quadrotor.make_state(params, position_m=[0.0, 0.0, 500.0])
    _, traj = run_steps(params, state, aggressive_commands(params, jax.random.PRNGKey(0), 1000))
    q = np.asarray(traj.quaternion_wxyz, np.float64)
    rot = np.asarray(quadrotor.quat_to_rotmat(traj.quaternion_wxyz), np.float64)
    err = np.abs(rot @ np.swapaxes(rot, -1, -2) - np.eye(3)).max()
    assert err < 1e-6
    assert np.abs(np.linalg.norm(q, axis=-1) - 1.0).max() < 1e-6
    assert np.abs(np.linalg.det(rot) - 1.0).max() < 1e-6
    assert np.abs(np.asarray(traj.body_rate_rad_s)).max() > 3.0  # the commands really were aggressive


def test_motor_speeds_and_commands_are_clipped(params):
    cmd = jnp.asarray([500.0, 100.0, -100.0, 100.0], jnp.float32)
    clipped = quadrotor.clip_command(params, cmd)
    np.testing.assert_allclose(clipped, [70.0, 6.0, -6.0, 4.0])
    state = quadrotor.make_state(params, plant=no_delay(params))
    _, traj = run_steps(params, state, hold(cmd, 50))
    w = np.asarray(traj.motor_speed_rad_s)
    assert w.min() >= params.motor.speed_min_rad_s and w.max() <= params.motor.speed_max_rad_s
    # Saturation is actually reached: the per-rotor thrust ceiling at full thrust ...
    assert w.max() == pytest.approx(np.sqrt(params.motor.thrust_max_per_rotor_n / 2e-7), rel=1e-4)
    # ... and the speed floor at minimum thrust with a roll command.
    _, traj = run_steps(params, state, hold([0.09, 6.0, 0.0, 0.0], 50))
    assert np.asarray(traj.motor_speed_rad_s).min() == pytest.approx(params.motor.speed_min_rad_s, rel=1e-3)
    # Speeds outside [W_min, W_max] (e.g. from a bad initial state) are clipped on the next step.
    odd = quadrotor.make_state(params, motor_speed_rad_s=[50.0, 5000.0, 1566.0, 1566.0], plant=no_delay(params))
    after = quadrotor.physics_step(params, odd, quadrotor.hover_command(params))
    assert float(after.motor_speed_rad_s[0]) == params.motor.speed_min_rad_s
    assert float(after.motor_speed_rad_s[1]) == params.motor.speed_max_rad_s


def test_vmap_over_1024_envs_equals_a_loop(params):
    n = 1024
    key_s, key_c = jax.random.split(jax.random.PRNGKey(1))
    base = quadrotor.make_state(params)
    states = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (n, *x.shape)), base)
    states = states.replace(
        velocity_m_s=jax.random.normal(key_s, (n, 3)),
        body_rate_rad_s=jax.random.normal(jax.random.fold_in(key_s, 1), (n, 3)),
    )
    cmds = aggressive_commands(params, key_c, 5, (n,))
    vmapped = jax.jit(jax.vmap(lambda s, c: quadrotor.step(params, s, c)))
    single = jitted_step(params)
    out = states
    for c in cmds:
        out = vmapped(out, c)
    for i in range(n):
        s = jax.tree_util.tree_map(lambda x, i=i: x[i], states)
        for c in cmds:
            s = single(s, c[i])
        np.testing.assert_allclose(s.position_m, out.position_m[i], rtol=1e-6, atol=1e-7)
        np.testing.assert_allclose(s.quaternion_wxyz, out.quaternion_wxyz[i], rtol=1e-6, atol=1e-7)
        np.testing.assert_allclose(s.motor_speed_rad_s, out.motor_speed_rad_s[i], rtol=1e-6)


def test_batched_arrays_equal_vmap(params):
    n = 64
    base = quadrotor.make_state(params)
    states = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (n, *x.shape)), base)
    cmds = aggressive_commands(params, jax.random.PRNGKey(5), 1, (n,))[0]
    a = jax.jit(lambda s, c: quadrotor.step(params, s, c))(states, cmds)
    b = jax.jit(jax.vmap(lambda s, c: quadrotor.step(params, s, c)))(states, cmds)
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b), strict=True):
        np.testing.assert_allclose(x, y, rtol=1e-6, atol=1e-7)


def test_quaternion_conversions(params):
    q = jax.random.normal(jax.random.PRNGKey(2), (500, 4))
    q = q / jnp.linalg.norm(q, axis=-1, keepdims=True)
    q = q * jnp.where(q[:, :1] < 0, -1.0, 1.0)
    rot = quadrotor.quat_to_rotmat(q)
    np.testing.assert_allclose(quadrotor.rotmat_to_quat(rot), q, atol=2e-6)
    # R(q) v equals the Hamilton product q v q*.
    v = jax.random.normal(jax.random.PRNGKey(3), (500, 3))
    w, x, y, z = (q[:, i] for i in range(4))
    u = jnp.stack([x, y, z], -1)
    t = 2.0 * jnp.cross(u, v)
    rotated = v + w[:, None] * t + jnp.cross(u, t)
    np.testing.assert_allclose(jnp.einsum("nij,nj->ni", rot, v), rotated, atol=1e-5)
    # Yaw quaternion: body x at angle psi in the world x-y plane.
    r = quadrotor.quat_to_rotmat(quadrotor.quat_from_yaw(jnp.float32(0.7)))
    np.testing.assert_allclose(r[:, 0], [np.cos(0.7), np.sin(0.7), 0.0], atol=1e-6)


def test_action_mapping(params):
    low, high = quadrotor.action_low_high(params)
    np.testing.assert_allclose(quadrotor.command_from_normalised(params, -jnp.ones(4)), low, rtol=1e-6)
    np.testing.assert_allclose(quadrotor.command_from_normalised(params, jnp.ones(4)), high, rtol=1e-6)
    np.testing.assert_allclose(quadrotor.command_from_normalised(params, 3 * jnp.ones(4)), high, rtol=1e-6)
    u = jnp.asarray([0.3, -0.2, 0.9, -0.7])
    back = quadrotor.normalised_from_command(params, quadrotor.command_from_normalised(params, u))
    np.testing.assert_allclose(back, u, atol=1e-6)


def test_domain_randomisation(params):
    off = quadrotor.sample_plant(params, jax.random.PRNGKey(0))
    for a, b in zip(jax.tree_util.tree_leaves(off), jax.tree_util.tree_leaves(quadrotor.nominal_plant(params)),
                    strict=True):
        np.testing.assert_array_equal(a, b)
    on = params.replace(randomisation=params.randomisation.__class__(
        **{**params.randomisation.__dict__, "enabled": True, "mass_enabled": True,
           "motor_time_constant_enabled": True, "command_delay_enabled": True}))
    plants = jax.vmap(lambda k: quadrotor.sample_plant(on, k))(jax.random.split(jax.random.PRNGKey(0), 2000))
    nominal = quadrotor.nominal_plant(params)
    kf = np.asarray(plants.thrust_coeff_n_per_rad_s2) / float(nominal.thrust_coeff_n_per_rad_s2)
    drag = np.asarray(plants.drag_coeff_n_s2_per_m2) / np.asarray(nominal.drag_coeff_n_s2_per_m2)
    mass = np.asarray(plants.mass_kg) / params.vehicle.mass_kg
    tau = np.asarray(plants.motor_time_constant_s) / params.motor.time_constant_s
    delay = np.asarray(plants.delay_steps)
    for values, (lo, hi) in [(kf, (0.95, 1.05)), (drag, (0.5, 1.5)), (mass, (0.9, 1.1)), (tau, (0.8, 1.2))]:
        assert values.min() >= lo - 1e-6 and values.max() <= hi + 1e-6
        assert values.max() - values.min() > 0.9 * (hi - lo)  # spread over the range, not constant
    assert np.corrcoef(drag[:, 0], drag[:, 1])[0, 1] < 0.1  # axes drawn independently
    assert delay.dtype == np.int32 and delay.min() == 10 and delay.max() == 30
    np.testing.assert_allclose(plants.motor_lag_decay, np.exp(-1e-3 / np.asarray(plants.motor_time_constant_s)),
                               rtol=1e-6)
    # The randomised plant changes the flight, the autopilot still uses nominal values.
    state = quadrotor.make_state(on, plant=jax.tree_util.tree_map(lambda x: x[0], plants))
    s = jitted_step(on)(state, quadrotor.hover_command(on))
    assert np.isfinite(np.asarray(s.position_m)).all()


def test_delay_outside_the_line_is_an_error(params):
    with pytest.raises(ValueError, match="outside"):
        quadrotor.nominal_plant(params, delay_s=0.5)


def test_randomisation_ranges_are_validated():
    data = params_mod.load()
    assert data.randomisation.command_delay_range_s[1] <= data.delay.max_command_delay_s
