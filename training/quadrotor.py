"""The 1 kHz quadrotor flight model (../shared/spec/vehicle.md sections 1-6), in JAX.

Pure functions over a `QuadState` pytree, written on arrays whose last axis holds the vector
components, so every function works for one vehicle (shape (3,)), for any leading batch shape, and
under `jax.vmap`/`jax.jit`/sharding alike. The model adopts the floating dtype of the state it is
given: float32 by default, float64 for reference runs (enable x64 first, see `precision.py`).

Conventions (stated once, tested in tests/test_quadrotor.py):
- world ENU, z up, gravity along -z; body FLU, body x = the net side, body z = thrust;
- quaternion scalar-first [w, x, y, z], rotating body vectors into the world (R = R(q));
- rotors [FR, BL, BR, FL]; commands [c, wx, wy, wz]: mass-normalised collective thrust (m/s^2)
  and body rates (rad/s).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from netcatch.params import Params, plant_values

Array = jax.Array

# Rotor spin signs s = [-1, -1, +1, +1] for [FR, BL, BR, FL] (FR, BL counter-clockwise) enter the
# yaw torques below as (BR + FL) - (FR + BL).
# Below this rotation angle per step the quaternion exponential uses its Taylor series: at 1e-4 rad
# the neglected terms are ~1e-20 relative, i.e. exact even in float64, and 0/0 is avoided.
SMALL_ANGLE_RAD = 1e-4
# Inner steps per scan iteration. Measured on the 2-core CPU (docs/benchmarks.md): 1 is fastest
# (unroll 2 and 5 are 22 % and 50 % slower), and a full Python unroll of all ten steps lets XLA
# duplicate producers across steps until compilation takes minutes.
INNER_UNROLL = 1


@struct.dataclass
class PlantParams:
    """Per-episode plant values (netcatch.params.plant_values, and the command delay): nominal, or sampled by domain
    randomisation at reset."""

    thrust_coeff_n_per_rad_s2: Array  # () plant k_f (the autopilot keeps the nominal one)
    drag_coeff_n_s2_per_m2: Array  # (3,) 0.5 rho Cd A_ref per body axis, times its scale
    mass_kg: Array  # ()
    motor_time_constant_s: Array  # ()
    motor_lag_decay: Array  # () exp(-dt_ll / tau_m), cached: the exact lag needs it every step
    delay_steps: Array  # () int32, command delay D in inner steps


@struct.dataclass
class QuadState:
    position_m: Array  # (3,) world
    velocity_m_s: Array  # (3,) world
    quaternion_wxyz: Array  # (4,) body -> world
    body_rate_rad_s: Array  # (3,) body
    motor_speed_rad_s: Array  # (4,) [FR, BL, BR, FL]
    command_history: Array  # (L, 4) last L issued commands, oldest first (the delay line)
    plant: PlantParams

# ----------------------------------------------------------------------------------------------
# Rotations. The hot path works on tuples of component arrays (x, y, z as separate arrays): XLA
# then sees only elementwise arithmetic and fuses the ten inner steps into few loops, with no
# stacking and slicing of small axes in between. Public helpers take and return stacked arrays.
# ----------------------------------------------------------------------------------------------

Vec = tuple[Array, ...]


def _components(a: Array) -> Vec:
    return tuple(a[..., i] for i in range(a.shape[-1]))


def _stack(c: Vec) -> Array:
    return jnp.stack(c, axis=-1)


def _rotmat_rows(q: Vec) -> tuple[Vec, Vec, Vec]:
    w, x, y, z = q
    return (
        (1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)),
        (2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)),
        (2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)),
    )


def quat_to_rotmat(q: Array) -> Array:
    """R(q), shape (..., 3, 3), for scalar-first unit quaternions (..., 4)."""
    return jnp.stack([_stack(row) for row in _rotmat_rows(_components(q))], axis=-2)


def rotmat_to_quat(rot: Array) -> Array:
    """Inverse of `quat_to_rotmat` (Shepperd's method, w >= 0), for single matrices or batches."""
    r = rot
    trace = r[..., 0, 0] + r[..., 1, 1] + r[..., 2, 2]
    candidates = jnp.stack(
        [
            jnp.stack([1 + trace, r[..., 2, 1] - r[..., 1, 2], r[..., 0, 2] - r[..., 2, 0],
                       r[..., 1, 0] - r[..., 0, 1]], axis=-1),
            jnp.stack([r[..., 2, 1] - r[..., 1, 2], 1 + 2 * r[..., 0, 0] - trace,
                       r[..., 0, 1] + r[..., 1, 0], r[..., 0, 2] + r[..., 2, 0]], axis=-1),
            jnp.stack([r[..., 0, 2] - r[..., 2, 0], r[..., 0, 1] + r[..., 1, 0],
                       1 + 2 * r[..., 1, 1] - trace, r[..., 1, 2] + r[..., 2, 1]], axis=-1),
            jnp.stack([r[..., 1, 0] - r[..., 0, 1], r[..., 0, 2] + r[..., 2, 0],
                       r[..., 1, 2] + r[..., 2, 1], 1 + 2 * r[..., 2, 2] - trace], axis=-1),
        ],
        axis=-2,
    )
    diag = jnp.stack([trace, r[..., 0, 0], r[..., 1, 1], r[..., 2, 2]], axis=-1)
    best = jnp.argmax(diag, axis=-1)
    q = jnp.take_along_axis(candidates, best[..., None, None], axis=-2)[..., 0, :]
    q = q / jnp.linalg.norm(q, axis=-1, keepdims=True)
    return q * jnp.where(q[..., :1] < 0, -1.0, 1.0)


def quat_from_yaw(yaw_rad: Array) -> Array:
    half = 0.5 * jnp.asarray(yaw_rad)
    zero = jnp.zeros_like(half)
    return jnp.stack([jnp.cos(half), zero, zero, jnp.sin(half)], axis=-1)


def _quat_multiply_exp(q: Vec, rotvec: Vec) -> Vec:
    """q * Exp(rotvec): right-multiplication by the rotation of angle |rotvec| about its axis."""
    theta_sq = rotvec[0] * rotvec[0] + rotvec[1] * rotvec[1] + rotvec[2] * rotvec[2]
    small = theta_sq < SMALL_ANGLE_RAD**2
    theta = jnp.sqrt(jnp.where(small, 1.0, theta_sq))
    half = 0.5 * theta
    dw = jnp.where(small, 1.0 - theta_sq / 8.0, jnp.cos(half))
    sin_half_over_theta = jnp.where(small, 0.5 - theta_sq / 48.0, jnp.sin(half) / theta)
    dx, dy, dz = (r * sin_half_over_theta for r in rotvec)
    w, x, y, z = q
    out = (
        w * dw - x * dx - y * dy - z * dz,
        w * dx + x * dw + y * dz - z * dy,
        w * dy - x * dz + y * dw + z * dx,
        w * dz + x * dy - y * dx + z * dw,
    )
    # Renormalising every inner step keeps |q| - 1 at rounding level (R orthonormal to ~1e-7).
    inv_norm = 1.0 / jnp.sqrt(sum(c * c for c in out))
    return tuple(c * inv_norm for c in out)


def _cross(a: Vec, b: Vec) -> Vec:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


# ----------------------------------------------------------------------------------------------
# Commands and the action box
# ----------------------------------------------------------------------------------------------


def action_low_high(params: Params) -> tuple[tuple[float, ...], tuple[float, ...]]:
    a = params.action
    rate = a.body_rate_max_rad_s
    low = (a.thrust_mass_normalised_min_m_s2, -rate[0], -rate[1], -rate[2])
    high = (a.thrust_mass_normalised_max_m_s2, rate[0], rate[1], rate[2])
    return low, high


def clip_command(params: Params, command: Array) -> Array:
    """Clip [c, wx, wy, wz] into the action box (vehicle.md section 4)."""
    low, high = action_low_high(params)
    return jnp.clip(command, jnp.asarray(low, command.dtype), jnp.asarray(high, command.dtype))


def command_from_normalised(params: Params, action: Array) -> Array:
    """Affine map of a policy output in [-1, 1]^4 onto the action box (clipped outside it)."""
    low, high = action_low_high(params)
    low_a, high_a = jnp.asarray(low, action.dtype), jnp.asarray(high, action.dtype)
    return clip_command(params, low_a + 0.5 * (action + 1.0) * (high_a - low_a))


def normalised_from_command(params: Params, command: Array) -> Array:
    """Inverse of `command_from_normalised` inside the box."""
    low, high = action_low_high(params)
    low_a, high_a = jnp.asarray(low, command.dtype), jnp.asarray(high, command.dtype)
    return 2.0 * (command - low_a) / (high_a - low_a) - 1.0


def hover_command(params: Params, dtype: jnp.dtype = jnp.float32) -> Array:
    return jnp.asarray([params.sim.gravity_m_s2, 0.0, 0.0, 0.0], dtype)


# ----------------------------------------------------------------------------------------------
# Construction: nominal and randomised plants, initial states
# ----------------------------------------------------------------------------------------------


def _plant(params: Params, kf_scale: Array, drag_scale: Array, mass_scale: Array,
           tau_scale: Array, delay_steps: Array, dtype: jnp.dtype) -> PlantParams:
    # The scales cast to dtype first: the Python-float parameters then join them in dtype (weak typing).
    drag = drag_scale.astype(dtype)
    values = plant_values(params, kf_scale.astype(dtype), tuple(drag[..., i] for i in range(3)),
                          mass_scale.astype(dtype), tau_scale.astype(dtype), jnp)
    return PlantParams(
        thrust_coeff_n_per_rad_s2=values.thrust_coeff_n_per_rad_s2,
        drag_coeff_n_s2_per_m2=jnp.stack(values.drag_coeff_n_s2_per_m2, axis=-1),
        mass_kg=values.mass_kg,
        motor_time_constant_s=values.motor_time_constant_s,
        motor_lag_decay=values.motor_lag_decay,
        delay_steps=delay_steps.astype(jnp.int32),
    )


def nominal_plant(params: Params, dtype: jnp.dtype = jnp.float32,
                  delay_s: float | None = None) -> PlantParams:
    """The nominal vehicle; `delay_s` overrides the parameter file's command delay."""
    delay = params.delay.command_delay_s if delay_s is None else delay_s
    steps = params.delay_steps(delay)
    if not 0 <= steps <= params.max_command_delay_steps:
        raise ValueError(
            f"command delay {delay * 1e3:.1f} ms outside [0, {params.delay.max_command_delay_s * 1e3:.1f}] ms"
            " (delay.max_command_delay_s)"
        )
    one = jnp.ones((), dtype)
    return _plant(params, one, jnp.ones(3, dtype), one, one, jnp.asarray(steps), dtype)


def sample_plant(params: Params, key: Array, dtype: jnp.dtype = jnp.float32) -> PlantParams:
    """Per-episode domain randomisation (vehicle.md section 6); nominal when it is disabled."""
    r = params.randomisation
    if not r.enabled:
        return nominal_plant(params, dtype)
    keys = jax.random.split(key, 5)

    def uniform(k: Array, lo_hi: tuple[float, float], shape: tuple[int, ...] = ()) -> Array:
        return jax.random.uniform(k, shape, dtype, lo_hi[0], lo_hi[1])

    one = jnp.ones((), dtype)
    mass = uniform(keys[2], r.mass_scale_range) if r.mass_enabled else one
    tau = uniform(keys[3], r.motor_time_constant_scale_range) if r.motor_time_constant_enabled else one
    if r.command_delay_enabled:
        delay_s = uniform(keys[4], r.command_delay_range_s).astype(jnp.float32)
        delay = jnp.round(delay_s / params.sim.dt_inner_s)
    else:
        delay = jnp.asarray(params.command_delay_steps)
    return _plant(params, uniform(keys[0], r.thrust_coeff_scale_range),
                  uniform(keys[1], r.drag_scale_range, (3,)), mass, tau, delay, dtype)


def make_state(
    params: Params,
    position_m: Array | None = None,
    velocity_m_s: Array | None = None,
    quaternion_wxyz: Array | None = None,
    body_rate_rad_s: Array | None = None,
    motor_speed_rad_s: Array | None = None,
    plant: PlantParams | None = None,
    dtype: jnp.dtype = jnp.float32,
) -> QuadState:
    """One vehicle; omitted fields default to hover at the origin (level, yaw 0, hover motor speed).

    The delay line starts full of the hover command [g, 0, 0, 0] (vehicle.md section 5).
    """

    def vec(value: Array | None, default: list[float]) -> Array:
        return jnp.asarray(default if value is None else value, dtype)

    hover_speed = params.hover_motor_speed_rad_s
    history_len = params.max_command_delay_steps
    return QuadState(
        position_m=vec(position_m, [0.0, 0.0, 0.0]),
        velocity_m_s=vec(velocity_m_s, [0.0, 0.0, 0.0]),
        quaternion_wxyz=vec(quaternion_wxyz, [1.0, 0.0, 0.0, 0.0]),
        body_rate_rad_s=vec(body_rate_rad_s, [0.0, 0.0, 0.0]),
        motor_speed_rad_s=vec(motor_speed_rad_s, [hover_speed] * 4),
        command_history=jnp.broadcast_to(hover_command(params, dtype), (history_len, 4)),
        plant=nominal_plant(params, dtype) if plant is None else plant,
    )


# ----------------------------------------------------------------------------------------------
# The model
# ----------------------------------------------------------------------------------------------


@struct.dataclass
class _Kinematics:
    """The integrated part of the state as component tuples (the hot-path representation)."""

    position_m: Vec
    velocity_m_s: Vec
    quaternion_wxyz: Vec
    body_rate_rad_s: Vec
    motor_speed_rad_s: Vec

    @classmethod
    def of(cls, state: QuadState) -> _Kinematics:
        return cls(*(_components(getattr(state, name)) for name in _KINEMATIC_FIELDS))

    def into(self, state: QuadState) -> QuadState:
        return state.replace(**{name: _stack(getattr(self, name)) for name in _KINEMATIC_FIELDS})


_KINEMATIC_FIELDS = ("position_m", "velocity_m_s", "quaternion_wxyz", "body_rate_rad_s", "motor_speed_rad_s")


def _autopilot(params: Params, w: Vec, command: Vec) -> Vec:
    v, m = params.vehicle, params.motor
    inertia = v.inertia_diag_kg_m2
    gains = params.autopilot.rate_gain_1_s
    gyro = _cross(w, tuple(inertia[i] * w[i] for i in range(3)))
    wrench = [v.mass_kg * command[0]] + [
        inertia[i] * gains[i] * (command[1 + i] - w[i]) + gyro[i] for i in range(3)
    ]
    mixer_inv = params.mixer_inverse()
    f_min, f_max = params.thrust_min_per_rotor_n, m.thrust_max_per_rotor_n
    speeds = []
    for r in range(4):
        thrust = jnp.clip(sum(float(mixer_inv[r, j]) * wrench[j] for j in range(4)), f_min, f_max)
        speeds.append(jnp.clip(jnp.sqrt(thrust / v.thrust_coeff_n_per_rad_s2), m.speed_min_rad_s, m.speed_max_rad_s))
    return tuple(speeds)


def autopilot(params: Params, body_rate_rad_s: Array, command: Array) -> Array:
    """Body-rate autopilot (section 4): command [c, w_cmd] and measured rates -> W_des (..., 4).

    Uses the nominal mass, inertia and k_f: the autopilot does not know the randomised plant.
    """
    return _stack(_autopilot(params, _components(body_rate_rad_s), _components(command)))


def _physics(params: Params, plant: PlantParams, s: _Kinematics, command: Vec) -> _Kinematics:
    v, dt = params.vehicle, params.sim.dt_inner_s
    inertia = v.inertia_diag_kg_m2
    w, motor = s.body_rate_rad_s, s.motor_speed_rad_s
    motor_des = _autopilot(params, w, command)

    f = tuple(plant.thrust_coeff_n_per_rad_s2 * m * m for m in motor)
    arm, kappa = v.arm_length_m, v.yaw_moment_coeff_m
    inv_tau = 1.0 / plant.motor_time_constant_s
    motor_accel = tuple((md - m) * inv_tau for md, m in zip(motor_des, motor, strict=True))
    # Each torque is (sum of two rotors) - (sum of the other two): the compiler may contract
    # multiply-adds (FMA), and this pairing keeps both halves the same expression, so equal rotor
    # speeds give exactly zero torque in float32 too (the hover equilibrium holds exactly).
    torque = (
        arm * ((f[1] + f[3]) - (f[0] + f[2])),
        arm * ((f[1] + f[2]) - (f[0] + f[3])),
        kappa * ((f[2] + f[3]) - (f[0] + f[1]))
        + v.rotor_inertia_kg_m2 * ((motor_accel[2] + motor_accel[3]) - (motor_accel[0] + motor_accel[1])),
    )

    rot = _rotmat_rows(s.quaternion_wxyz)
    vel = s.velocity_m_s
    vel_body = tuple(sum(rot[j][i] * vel[j] for j in range(3)) for i in range(3))  # R^T v
    drag = tuple(-plant.drag_coeff_n_s2_per_m2[..., i] * vel_body[i] * jnp.abs(vel_body[i]) for i in range(3))
    force_body = (drag[0], drag[1], drag[2] + (f[0] + f[1] + f[2] + f[3]))
    inv_mass = 1.0 / plant.mass_kg
    accel = [sum(rot[i][j] * force_body[j] for j in range(3)) * inv_mass for i in range(3)]
    accel[2] = accel[2] - params.sim.gravity_m_s2

    gyro = _cross(w, tuple(inertia[i] * w[i] for i in range(3)))
    rate_dot = tuple((torque[i] - gyro[i]) / inertia[i] for i in range(3))

    decay = plant.motor_lag_decay
    lo, hi = params.motor.speed_min_rad_s, params.motor.speed_max_rad_s
    return _Kinematics(
        position_m=tuple(p + dt * u for p, u in zip(s.position_m, vel, strict=True)),
        velocity_m_s=tuple(u + dt * a for u, a in zip(vel, accel, strict=True)),
        quaternion_wxyz=_quat_multiply_exp(s.quaternion_wxyz, tuple(dt * wi for wi in w)),
        body_rate_rad_s=tuple(wi + dt * d for wi, d in zip(w, rate_dot, strict=True)),
        motor_speed_rad_s=tuple(
            jnp.clip(md + (m - md) * decay, lo, hi) for m, md in zip(motor, motor_des, strict=True)
        ),
    )


def physics_step(params: Params, state: QuadState, applied_command: Array) -> QuadState:
    """One 1 ms inner step (section 2): autopilot, forces from the current W, explicit update.

    All right-hand sides use the state at the start of the step. `applied_command` is the
    command after the delay line; the delay line itself is untouched.
    """
    kin = _physics(params, state.plant, _Kinematics.of(state), _components(applied_command))
    return kin.into(state)


def delay_line(history: Array, issued: Array, delay_steps: Array) -> tuple[Array, Array]:
    """Push commands issued on consecutive inner steps through the D-step delay line.

    history (..., L, 4): the last L issued commands, oldest first; issued (..., n, 4);
    delay_steps (...) with 0 <= D <= L. Returns (history after the push, applied (..., n, 4)),
    where applied[k] is the command issued D inner steps before issued[k], exactly.
    This is the 1 kHz ring buffer of vehicle.md section 5 written as a shift register: for the
    small L here a shift beats the scatter a ring index costs under vmap, and D = 0 needs no case.
    """
    history_len = history.shape[-2]
    n = issued.shape[-2]
    window = jnp.concatenate([history, issued], axis=-2)
    index = history_len + jnp.arange(n) - delay_steps[..., None]
    applied = jnp.take_along_axis(window, index[..., None], axis=-2)
    return window[..., n:, :], applied


def step_inner(params: Params, state: QuadState, command: Array) -> QuadState:
    """One 1 ms step with a command issued at this inner step (for 1 kHz issuing and tests)."""
    command = clip_command(params, command)
    history, applied = delay_line(state.command_history, command[..., None, :], state.plant.delay_steps)
    return physics_step(params, state.replace(command_history=history), applied[..., 0, :])


def step(params: Params, state: QuadState, command: Array) -> QuadState:
    """One 10 ms environment step: the command is issued at each of the 10 inner steps."""
    n = params.sim.inner_steps_per_env_step
    command = clip_command(params, command)
    issued = jnp.broadcast_to(command[..., None, :], (*command.shape[:-1], n, 4))
    history, applied = delay_line(state.command_history, issued, state.plant.delay_steps)
    applied_by_step = jnp.moveaxis(applied, -2, 0)  # (n, ..., 4): scan over the inner steps

    def inner(kin: _Kinematics, command: Array) -> tuple[_Kinematics, None]:
        return _physics(params, state.plant, kin, _components(command)), None

    kin, _ = jax.lax.scan(inner, _Kinematics.of(state), applied_by_step, unroll=INNER_UNROLL)
    return kin.into(state.replace(command_history=history))
