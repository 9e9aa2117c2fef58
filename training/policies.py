"""Policies: the heuristic baselines (interception.md section 6) and the interface learned ones share.

A policy maps its own agent's observation (..., 24) to a normalised action (..., 4) in [-1, 1],
carrying whatever internal state it needs:

    policy_state = policy.init(obs)                     # at the start of an episode
    policy_state, action = policy.act(policy_state, obs, key)

Heuristics see exactly what a learned policy sees (the observation: own velocity and attitude, the
opponent's relative position and velocity, wall distances, which also give the own position), and
fly through the SE(3) controller. `heuristic` turns a name into one; training/runs.py and
netcatch/policy_specs.py load checkpoints and export folders.

Beyond the paper, `ppa` (Pure Pursuit with an approach-speed profile) is a training teacher, not a
baseline: it flies along the line of sight like PP, but at min(v_far, k_approach * range) and never
below v_min. Far away (small arena) it closes faster than the 4 m/s APF evader can run, near the target it slows
down, so it neither overshoots into a wall nor stalls next to a hovering target. Small arena,
2,000 episodes (seed 777): APF 83.8 % catches (PP 74.7 %), pursuer crashes 3.6 % (PP 6.3 %),
Hover 99.1 %. A plain faster PP crashes more (5 m/s: 12.6 %, 7 m/s: 31 %), and a braking limit
on the commanded velocity towards each wall did not help (the SE(3) loop overshoots the command).
Large arena (10 m/s far away, as fast as APF there; 3 m/s per metre of range, floor 3 m/s), where the evaders
run away faster, ppa also leads its target: it adds approach_lead_gain (0.4) times the target's velocity to the
command, saturated at the far speed, so that near the target it matches its motion instead of trailing it.
10,000 episodes, seed 0: APF 72.5 % (without the lead 70.2 %, PP 49.6 %), the large learned evader 66.5 %
(PP 52.8 %). It is loadable wherever a pursuer heuristic is (`netcatch eval --pursuer ppa`).
"""

from __future__ import annotations

import typing
from dataclasses import dataclass

import jax
import jax.numpy as jnp

from netcatch.params import ArenaParams, Params
from netcatch.training import quadrotor, se3

Array = jax.Array
PURSUER_HEURISTICS = ("pp", "frpn")  # the paper's baselines
PURSUER_TEACHERS = ("pp", "ppa")  # what the pursuer can imitate (training/imitation.py, envs.py)
EVADER_HEURISTICS = ("hover", "apf")
_EPS = 1e-3


class Policy(typing.Protocol):
    """Also a pytree (jax.tree_util): weights are its leaves, the rest its static structure, so that the episode
    runners take it as an argument of one compiled program (training/evaluate.py)."""

    name: str

    def init(self, obs: Array) -> typing.Any: ...

    def act(self, policy_state: typing.Any, obs: Array, key: Array) -> tuple[typing.Any, Array]: ...


class PolicyLoadError(ValueError):
    """A policy name or checkpoint that cannot be used; the message says why."""


@dataclass(frozen=True)
class Decoded:
    """What an observation says, in physical units."""

    position_m: Array
    velocity_m_s: Array
    rot: Array  # (..., 3, 3)
    opponent_offset_m: Array  # p_o - p_i
    opponent_velocity_m_s: Array  # v_o - v_i (relative)


def decode(arena: ArenaParams, obs: Array) -> Decoded:
    kp, kv = arena.position_scale_m, arena.velocity_scale_m_s
    walls = obs[..., 18:24] * kp  # +x, -x, +y, -y, ceiling, ground
    position = jnp.stack([0.5 * (walls[..., 1] - walls[..., 0]), 0.5 * (walls[..., 3] - walls[..., 2]),
                          walls[..., 5]], axis=-1)
    return Decoded(
        position_m=position,
        velocity_m_s=obs[..., 0:3] * kv,
        rot=obs[..., 3:12].reshape(*obs.shape[:-1], 3, 3),
        opponent_offset_m=obs[..., 12:15] * kp,
        opponent_velocity_m_s=obs[..., 15:18] * kv,
    )


def heading(rot: Array) -> Array:
    return jnp.arctan2(rot[..., 1, 0], rot[..., 0, 0])


def _wrap(angle: Array) -> Array:
    return (angle + jnp.pi) % (2 * jnp.pi) - jnp.pi


def _net_yaw(params: Params, d: Decoded) -> Array:
    """Yaw that points the net (body x) at the evader, clamped near the current heading so the
    SE(3) attitude error stays in its well-behaved range."""
    psi = heading(d.rot)
    target = jnp.arctan2(d.opponent_offset_m[..., 1], d.opponent_offset_m[..., 0])
    step = params.baselines.pursuer_yaw_step_max_rad
    return psi + jnp.clip(_wrap(target - psi), -step, step)


def _saturate(x: Array, limit: float) -> Array:
    norm = jnp.linalg.norm(x, axis=-1, keepdims=True)
    return x * jnp.minimum(1.0, limit / jnp.maximum(norm, 1e-9))


def pursuit_speed_m_s(arena: ArenaParams, range_m: Array, approach: bool) -> Array:
    """PP's v_max; with `approach` the teacher ppa's min(v_far, k_approach * range), never below v_min."""
    if not approach:
        return jnp.full_like(range_m, arena.heuristic_speed_m_s)
    return jnp.clip(arena.approach_gain_1_s * range_m, arena.approach_speed_min_m_s, arena.approach_speed_far_m_s)


def pursuit_velocity_m_s(arena: ArenaParams, offset_m: Array, target_velocity_m_s: Array, approach: bool) -> Array:
    """PP's (or, with `approach`, the teacher ppa's) velocity reference: along the line of sight at
    pursuit_speed_m_s; ppa adds approach_lead_gain times the target's velocity, saturated at approach_speed_far_m_s."""
    range_m = jnp.linalg.norm(offset_m, axis=-1, keepdims=True)
    los = offset_m / jnp.maximum(range_m, _EPS)
    velocity = pursuit_speed_m_s(arena, range_m, approach) * los
    if approach and arena.approach_lead_gain:  # a static choice: no lead leaves ppa's command bit for bit as it was
        velocity = _saturate(velocity + arena.approach_lead_gain * target_velocity_m_s, arena.approach_speed_far_m_s)
    return velocity


def pure_pursuit_command(params: Params, arena: ArenaParams, obs: Array, approach: bool = False) -> Array:
    """PP (or, with `approach`, the teacher ppa) through the SE(3) controller's velocity mode."""
    d = decode(arena, obs)
    velocity = pursuit_velocity_m_s(arena, d.opponent_offset_m, d.opponent_velocity_m_s + d.velocity_m_s, approach)
    ref = se3.reference(velocity_m_s=velocity, yaw_rad=_net_yaw(params, d), dtype=obs.dtype)
    return se3.command_from_pose(params, d.position_m, d.velocity_m_s, d.rot, ref, "velocity")


def frpn_acceleration(params: Params, offset_m: Array, relative_velocity_m_s: Array) -> Array:
    """FRPN (Pliska et al. 2024) in its singularity-free form, saturated by norm."""
    b = params.baselines
    dp, dv = offset_m, relative_velocity_m_s
    range_m = jnp.maximum(jnp.linalg.norm(dp, axis=-1, keepdims=True), _EPS)
    speed = jnp.linalg.norm(dv, axis=-1, keepdims=True)
    a_lpn = (speed**2 / range_m**2) * dp + (speed / range_m) * dv
    return _saturate(b.frpn_gain * ((1.0 - b.frpn_weight) * a_lpn + b.frpn_weight * dp), b.frpn_accel_max_m_s2)


def frpn_command(params: Params, arena: ArenaParams, obs: Array) -> Array:
    d = decode(arena, obs)
    accel = frpn_acceleration(params, d.opponent_offset_m, d.opponent_velocity_m_s)
    ref = se3.reference(accel_m_s2=accel, yaw_rad=_net_yaw(params, d), dtype=obs.dtype)
    return se3.command_from_pose(params, d.position_m, d.velocity_m_s, d.rot, ref, "acceleration")


def apf_velocity(params: Params, arena: ArenaParams, position_m: Array, offset_to_pursuer_m: Array) -> Array:
    """APF (after DACOOP-A): away from the pursuer, pushed back from the evader-zone faces."""
    away = -offset_to_pursuer_m / jnp.maximum(jnp.sum(offset_to_pursuer_m**2, axis=-1, keepdims=True), _EPS**2)
    away = away / jnp.maximum(jnp.linalg.norm(away, axis=-1, keepdims=True), 1e-9)
    half_xy, zc, hz = 0.5 * arena.evader_zone_xy_m, 0.5 * arena.height_m, 0.5 * arena.evader_zone_height_m
    x, y, z = position_m[..., 0], position_m[..., 1], position_m[..., 2]
    # Faces +x, -x, +y, -y, top, bottom: distance inside and inward normal.
    distances = jnp.stack([half_xy - x, x + half_xy, half_xy - y, y + half_xy, zc + hz - z, z - (zc - hz)], -1)
    normals = jnp.asarray([[-1, 0, 0], [1, 0, 0], [0, -1, 0], [0, 1, 0], [0, 0, -1], [0, 0, 1]], position_m.dtype)
    rho = jnp.maximum(distances - arena.body_radius_m, params.baselines.apf_clearance_floor_m)
    rho0, eta = arena.apf_influence_m, arena.apf_gain_m3
    magnitude = jnp.where(rho < rho0, eta * (1.0 / rho - 1.0 / rho0) / rho**2, 0.0)
    total = away + jnp.sum(magnitude[..., None] * normals, axis=-2)
    return arena.heuristic_speed_m_s * total / jnp.maximum(jnp.linalg.norm(total, axis=-1, keepdims=True), 1e-9)


def apf_command(params: Params, arena: ArenaParams, obs: Array) -> Array:
    d = decode(arena, obs)
    velocity = apf_velocity(params, arena, d.position_m, d.opponent_offset_m)
    ref = se3.reference(velocity_m_s=velocity, yaw_rad=heading(d.rot), dtype=obs.dtype)
    return se3.command_from_pose(params, d.position_m, d.velocity_m_s, d.rot, ref, "velocity")


def hover_command(params: Params, arena: ArenaParams, obs: Array, spawn: Array) -> Array:
    """Position hold at the spawn point; spawn = [x, y, z, yaw]."""
    d = decode(arena, obs)
    ref = se3.reference(position_m=spawn[..., :3], yaw_rad=spawn[..., 3], dtype=obs.dtype)
    return se3.command_from_pose(params, d.position_m, d.velocity_m_s, d.rot, ref, "position")


@jax.tree_util.register_static  # a pytree without leaves: all of it is the program's structure
@dataclass(frozen=True)
class HeuristicPolicy:
    """One of pp, frpn, ppa (pursuers) and hover, apf (evaders); stateless but for Hover's spawn point."""

    name: str
    params: Params
    arena: ArenaParams

    def init(self, obs: Array) -> Array:
        if self.name != "hover":
            return jnp.zeros((*obs.shape[:-1], 0), obs.dtype)
        d = decode(self.arena, obs)
        return jnp.concatenate([d.position_m, heading(d.rot)[..., None]], axis=-1)

    def act(self, policy_state: Array, obs: Array, key: Array) -> tuple[Array, Array]:
        del key  # deterministic
        p, a = self.params, self.arena
        if self.name in ("pp", "ppa"):
            cmd = pure_pursuit_command(p, a, obs, approach=self.name == "ppa")
        elif self.name == "frpn":
            cmd = frpn_command(p, a, obs)
        elif self.name == "apf":
            cmd = apf_command(p, a, obs)
        else:
            cmd = hover_command(p, a, obs, policy_state)
        return policy_state, quadrotor.normalised_from_command(p, cmd)


def heuristic_names(role: typing.Literal["pursuer", "evader"]) -> tuple[str, ...]:
    """The heuristics that can fly `role` (the pursuer's include the ppa teacher)."""
    return (*PURSUER_HEURISTICS, "ppa") if role == "pursuer" else EVADER_HEURISTICS


def heuristic(spec: str, role: typing.Literal["pursuer", "evader"], params: Params,
              arena_name: str) -> HeuristicPolicy | None:
    """The heuristic named `spec` for `role`, or None where `spec` names none (a path, for the loaders above this
    module: training/runs.py, netcatch/policy_specs.py); the other role's heuristic is an error."""
    names = heuristic_names(role)
    if spec in names:
        return HeuristicPolicy(spec, params, params.arena(arena_name))
    other = EVADER_HEURISTICS if role == "pursuer" else PURSUER_HEURISTICS
    if spec in other:
        raise PolicyLoadError(f"'{spec}' is {'an evader' if role == 'pursuer' else 'a pursuer'} heuristic; "
                              f"{role} heuristics are {names}")
    return None
