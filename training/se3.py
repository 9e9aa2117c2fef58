"""SE(3) geometric controller (Lee et al., CDC 2010) on the body-rate interface (vehicle.md section 7).

Maps the vehicle state and a reference to a command [c, wx, wy, wz] in the policies' action box, so
heuristic baselines and position/velocity commands drive the same autopilot as a learned policy.
Modes: "position" (p_d, v_d, a_d feed-forward), "velocity" (v_cmd) and "acceleration" (a_cmd).
Works on single vehicles and on batches (leading axes), like the flight model.

Limitation (Lee's attitude error): e_R vanishes for a half-turn error and flips the sign of the tilt
correction beyond 90 degrees, so callers slew large yaw changes (the demo and the pursuer baselines do).
"""

from __future__ import annotations

import typing

import jax
import jax.numpy as jnp
from flax import struct

from netcatch.params import Params
from netcatch.training import quadrotor

Array = jax.Array
Mode = typing.Literal["position", "velocity", "acceleration"]
MODES: tuple[str, ...] = typing.get_args(Mode)
_EPS = 1e-9


@struct.dataclass
class Reference:
    position_m: Array  # (..., 3) p_d (position mode)
    velocity_m_s: Array  # (..., 3) v_d (position mode) or v_cmd (velocity mode)
    accel_m_s2: Array  # (..., 3) a_d feed-forward (position mode) or a_cmd (acceleration mode)
    yaw_rad: Array  # (...) psi_d
    yaw_rate_rad_s: Array  # (...) feed-forward body yaw rate


def reference(
    position_m: Array | None = None,
    velocity_m_s: Array | None = None,
    accel_m_s2: Array | None = None,
    yaw_rad: Array | float = 0.0,
    yaw_rate_rad_s: Array | float = 0.0,
    dtype: jnp.dtype = jnp.float32,
) -> Reference:
    """A reference with omitted entries zero; batch shapes broadcast against each other."""
    zero3 = jnp.zeros(3, dtype)
    vecs = [zero3 if x is None else jnp.asarray(x, dtype) for x in (position_m, velocity_m_s, accel_m_s2)]
    yaw, rate = jnp.asarray(yaw_rad, dtype), jnp.asarray(yaw_rate_rad_s, dtype)
    batch = jnp.broadcast_shapes(*(v.shape[:-1] for v in vecs), yaw.shape, rate.shape)
    vecs = [jnp.broadcast_to(v, (*batch, 3)) for v in vecs]
    return Reference(*vecs, jnp.broadcast_to(yaw, batch), jnp.broadcast_to(rate, batch))


def _normalise(x: Array) -> Array:
    return x / jnp.maximum(jnp.linalg.norm(x, axis=-1, keepdims=True), _EPS)


def _saturate_norm(x: Array, limit: float) -> Array:
    norm = jnp.linalg.norm(x, axis=-1, keepdims=True)
    return x * jnp.minimum(1.0, limit / jnp.maximum(norm, _EPS))


def desired_acceleration(params: Params, position_m: Array, velocity_m_s: Array, ref: Reference,
                         mode: Mode) -> Array:
    """a_des before saturation, per mode."""
    g = params.se3
    kp = jnp.asarray(g.position_gain_1_s2, position_m.dtype)
    kv = jnp.asarray(g.velocity_gain_1_s, position_m.dtype)
    if mode == "position":
        return -kp * (position_m - ref.position_m) - kv * (velocity_m_s - ref.velocity_m_s) + ref.accel_m_s2
    if mode == "velocity":
        return kv * (ref.velocity_m_s - velocity_m_s)
    if mode == "acceleration":
        return ref.accel_m_s2
    raise ValueError(f"unknown SE(3) mode {mode!r}; expected one of {MODES}")


def command(params: Params, state: quadrotor.QuadState, ref: Reference, mode: Mode = "position") -> Array:
    """[c, wx, wy, wz] for the autopilot, clipped into the action box."""
    rot = quadrotor.quat_to_rotmat(state.quaternion_wxyz)
    return command_from_pose(params, state.position_m, state.velocity_m_s, rot, ref, mode)


def command_from_pose(params: Params, position_m: Array, velocity_m_s: Array, rot: Array, ref: Reference,
                      mode: Mode = "position") -> Array:
    """`command` from position, velocity and attitude matrix alone (what a heuristic observes)."""
    g = params.se3
    dtype = position_m.dtype
    a_des = _saturate_norm(desired_acceleration(params, position_m, velocity_m_s, ref, mode), g.accel_max_m_s2)
    thrust_acc = a_des + jnp.asarray([0.0, 0.0, params.sim.gravity_m_s2], dtype)  # F_d / m
    if g.tilt_limit_enabled:
        # Shrink the horizontal part so that the angle from vertical stays below tilt_max.
        vertical = jnp.maximum(thrust_acc[..., 2:], _EPS)
        horizontal = thrust_acc[..., :2]
        limit = vertical * jnp.tan(g.tilt_max_rad)
        norm_h = jnp.linalg.norm(horizontal, axis=-1, keepdims=True)
        horizontal = horizontal * jnp.minimum(1.0, limit / jnp.maximum(norm_h, _EPS))
        thrust_acc = jnp.concatenate([horizontal, vertical], axis=-1)

    body_z = rot[..., :, 2]
    collective = jnp.sum(thrust_acc * body_z, axis=-1)  # projection on the current body z axis

    b3d = _normalise(thrust_acc)
    c1 = jnp.stack([jnp.cos(ref.yaw_rad), jnp.sin(ref.yaw_rad), jnp.zeros_like(ref.yaw_rad)], axis=-1)
    b2d = _normalise(jnp.cross(b3d, c1))
    b1d = jnp.cross(b2d, b3d)
    rot_des = jnp.stack([b1d, b2d, b3d], axis=-1)  # columns

    rt = jnp.swapaxes(rot, -1, -2)
    rdt = jnp.swapaxes(rot_des, -1, -2)
    err = 0.5 * (rdt @ rot - rt @ rot_des)
    e_rot = jnp.stack([err[..., 2, 1], err[..., 0, 2], err[..., 1, 0]], axis=-1)  # vee

    yaw_ff = jnp.stack([jnp.zeros_like(ref.yaw_rate_rad_s)] * 2 + [ref.yaw_rate_rad_s], axis=-1)
    rates = -g.attitude_gain_1_s * e_rot + yaw_ff
    return quadrotor.clip_command(params, jnp.concatenate([collective[..., None], rates], axis=-1))
