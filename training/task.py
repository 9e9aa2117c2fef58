"""The two-drone pursuit-evasion task (../shared/spec/interception.md sections 1-4), Brax style.

Pure functions over a `TaskState` for ONE environment; batch with `jax.vmap`, shard the batch like
the flight model. Agent index 0 is the pursuer, 1 the evader, everywhere: the drones' `QuadState`
has a leading axis of 2, observations are (2, 24), rewards (2,), actions (2, 4) in [-1, 1].

Per 10 ms step, in the spec's order: catch (checked on the swept relative motion over the step, so a
fast pass cannot tunnel through the net), crash per agent, contact (penalty only), timeout.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from netcatch import contracts
from netcatch.params import ArenaParams, Params
from netcatch.training import quadrotor

Array = jax.Array

PURSUER, EVADER = 0, 1
# Done reasons (netcatch/contracts.py), in the order they are checked; RUNNING while the episode goes on.
DONE_REASONS, OBS_SIZE = contracts.DONE_REASONS, contracts.OBS_SIZE
RUNNING, CATCH, PURSUER_CRASH, EVADER_CRASH, DOUBLE_CRASH, TIMEOUT = (DONE_REASONS.index(name) for name in (
    "running", "catch", "pursuer_crash", "evader_crash", "double_crash", "timeout"))
CRITIC_SIZE = 2 * (3 + 3 + 9) + 4
REWARD_TERMS = ("catch", "distance", "contact", "crash", "command", "boundary")
# Golden-section iterations for the swept catch: the interval shrinks to 0.618^32 = 2e-7 of the step.
SWEPT_ITERATIONS = 32


@struct.dataclass
class TaskState:
    drones: quadrotor.QuadState  # leading axis 2: [pursuer, evader]
    step_count: Array  # () int32, steps taken in this episode


@struct.dataclass
class StepResult:
    state: TaskState
    obs: Array  # (2, 24), after the step (of the next episode's start after an auto-reset)
    critic: Array  # (2, 34) centralised critic inputs, before any auto-reset
    reward: Array  # (2,) [pursuer, evader]
    reward_terms: dict[str, Array]  # each (2,): the signed contribution of every term
    done: Array  # () bool
    reason: Array  # () int32, one of DONE_REASONS' indices
    net_distance_m: Array  # () closest evader-to-net distance over the step
    commands: Array  # (2, 4) the commands the actions mapped to


# ----------------------------------------------------------------------------------------------
# Geometry
# ----------------------------------------------------------------------------------------------


def point_to_net_distance(q_body: Array, net_radius_m: float) -> Array:
    """Distance from a point (pursuer body frame, relative to its centre) to the net disc.

    The disc has centre [R, 0, 0] and normal body x; both faces and the rim count.
    """
    q = q_body - jnp.asarray([net_radius_m, 0.0, 0.0], q_body.dtype)
    h = q[..., 0]
    rho = jnp.sqrt(q[..., 1] ** 2 + q[..., 2] ** 2)
    outside = jnp.maximum(rho - net_radius_m, 0.0)
    return jnp.sqrt(outside**2 + h**2)


def swept_net_distance(q_start: Array, q_end: Array, net_radius_m: float) -> Array:
    """Minimum distance to the net along the straight segment q_start -> q_end (body frame).

    The distance to a convex set is convex along a line, so golden-section search finds the minimum.
    """
    golden = 0.6180339887498949

    def dist(s: Array) -> Array:
        return point_to_net_distance(q_start + s[..., None] * (q_end - q_start), net_radius_m)

    lo = jnp.zeros(q_start.shape[:-1], q_start.dtype)
    hi = jnp.ones_like(lo)

    def body(_: int, bounds: tuple[Array, Array]) -> tuple[Array, Array]:
        lo, hi = bounds
        a = hi - golden * (hi - lo)
        b = lo + golden * (hi - lo)
        left_better = dist(a) < dist(b)
        return jnp.where(left_better, lo, a), jnp.where(left_better, b, hi)

    lo, hi = jax.lax.fori_loop(0, SWEPT_ITERATIONS, body, (lo, hi))
    best = jnp.minimum(dist(0.5 * (lo + hi)), jnp.minimum(dist(jnp.zeros_like(lo)), dist(jnp.ones_like(lo))))
    return best


def evader_in_pursuer_frame(drones: quadrotor.QuadState) -> Array:
    """R_P^T (p_E - p_P): the evader's position in the pursuer's body frame."""
    rot_p = quadrotor.quat_to_rotmat(drones.quaternion_wxyz[PURSUER])
    return rot_p.T @ (drones.position_m[EVADER] - drones.position_m[PURSUER])


def net_centre(drones: quadrotor.QuadState, arena: ArenaParams) -> Array:
    rot_p = quadrotor.quat_to_rotmat(drones.quaternion_wxyz[PURSUER])
    return drones.position_m[PURSUER] + arena.net_radius_m * rot_p[:, 0]


def crashed(arena: ArenaParams, drones: quadrotor.QuadState) -> Array:
    """(2,) bool: body sphere touching a wall, the ceiling or the ground, or a non-finite state."""
    p = drones.position_m
    half, r = 0.5 * arena.size_xy_m, arena.body_radius_m
    outside = (jnp.abs(p[:, 0]) > half - r) | (jnp.abs(p[:, 1]) > half - r) | (p[:, 2] < r) | (
        p[:, 2] > arena.height_m - r
    )
    values = (drones.position_m, drones.velocity_m_s, drones.quaternion_wxyz, drones.body_rate_rad_s)
    finite = jnp.all(jnp.isfinite(jnp.concatenate(values, axis=1)), axis=1)
    return outside | ~finite


def zone_signed_distance(arena: ArenaParams, position_m: Array) -> Array:
    """Signed distance to the nearest evader-zone face, positive inside, negative outside."""
    half_xy = 0.5 * arena.evader_zone_xy_m
    centre_z = 0.5 * arena.height_m
    half_z = 0.5 * arena.evader_zone_height_m
    inside = jnp.stack(
        [half_xy - jnp.abs(position_m[..., 0]), half_xy - jnp.abs(position_m[..., 1]),
         half_z - jnp.abs(position_m[..., 2] - centre_z)],
        axis=-1,
    )
    return jnp.min(inside, axis=-1)


def boundary_penalty(params: Params, arena: ArenaParams, position_m: Array) -> Array:
    """phi_bnd: zero farther than d_th inside the zone, exp((d_th - d)/s) - 1 closer (exponent clipped)."""
    r = params.reward
    d = zone_signed_distance(arena, position_m)
    exponent = jnp.minimum((r.boundary_threshold_m - d) / r.boundary_scale_m, r.boundary_exponent_max)
    return jnp.where(d < r.boundary_threshold_m, jnp.exp(exponent) - 1.0, 0.0)


# ----------------------------------------------------------------------------------------------
# Observations (section 3)
# ----------------------------------------------------------------------------------------------


def wall_distances(arena: ArenaParams, position_m: Array) -> Array:
    """Distances to the +x, -x, +y, -y walls, the ceiling and the ground (..., 6)."""
    half = 0.5 * arena.size_xy_m
    x, y, z = position_m[..., 0], position_m[..., 1], position_m[..., 2]
    return jnp.stack([half - x, x + half, half - y, y + half, arena.height_m - z, z], axis=-1)


def observe(params: Params, arena: ArenaParams, drones: quadrotor.QuadState) -> Array:
    """(2, 24): per agent [v/k_v, vec(R) row-major, (p_o - p_i)/k_p, (v_o - v_i)/k_v, walls/k_p]."""
    kp, kv = arena.position_scale_m, arena.velocity_scale_m_s
    p, v = drones.position_m, drones.velocity_m_s
    rot = quadrotor.quat_to_rotmat(drones.quaternion_wxyz).reshape(2, 9)
    opp_p, opp_v = p[::-1], v[::-1]
    obs = jnp.concatenate([v / kv, rot, (opp_p - p) / kp, (opp_v - v) / kv, wall_distances(arena, p) / kp], axis=1)
    clip = params.task.observation_clip
    return jnp.clip(obs, -clip, clip)


def critic_inputs(params: Params, arena: ArenaParams, drones: quadrotor.QuadState, actions: Array) -> Array:
    """(2, 34): both agents' p/k_p, v/k_v, vec(R) (pursuer first), then the opponent's action."""
    kp, kv = arena.position_scale_m, arena.velocity_scale_m_s
    rot = quadrotor.quat_to_rotmat(drones.quaternion_wxyz).reshape(2, 9)
    joint = jnp.concatenate([drones.position_m / kp, drones.velocity_m_s / kv, rot], axis=1).reshape(-1)
    clip = params.task.observation_clip
    joint = jnp.clip(joint, -clip, clip)
    return jnp.stack([jnp.concatenate([joint, actions[EVADER]]), jnp.concatenate([joint, actions[PURSUER]])])


# ----------------------------------------------------------------------------------------------
# Reset and step
# ----------------------------------------------------------------------------------------------


def reset(params: Params, arena_name: str, key: Array, dtype: jnp.dtype = jnp.float32) -> tuple[TaskState, Array]:
    """Both drones at rest, level, random yaw; pursuer anywhere with a margin, evader in its zone."""
    arena = params.arena(arena_name)
    k_pos_p, k_pos_e, k_yaw, k_plant = jax.random.split(key, 4)
    n = params.task.spawn_tries
    half, margin = 0.5 * arena.size_xy_m, params.task.pursuer_spawn_margin_m
    low_p = jnp.asarray([-half + margin, -half + margin, margin], dtype)
    high_p = jnp.asarray([half - margin, half - margin, arena.height_m - margin], dtype)
    zone_half, zc, zh = 0.5 * arena.evader_zone_xy_m, 0.5 * arena.height_m, 0.5 * arena.evader_zone_height_m
    low_e = jnp.asarray([-zone_half, -zone_half, zc - zh], dtype)
    high_e = jnp.asarray([zone_half, zone_half, zc + zh], dtype)
    cand_p = jax.random.uniform(k_pos_p, (n, 3), dtype, low_p, high_p)
    cand_e = jax.random.uniform(k_pos_e, (n, 3), dtype, low_e, high_e)
    far_enough = jnp.linalg.norm(cand_p - cand_e, axis=1) >= arena.min_spawn_separation_m
    pick = jnp.argmax(far_enough)  # the first candidate pair that satisfies the separation
    position = jnp.stack([cand_p[pick], cand_e[pick]])
    yaw = jax.random.uniform(k_yaw, (2,), dtype, -jnp.pi, jnp.pi)
    plants = jax.vmap(lambda k: quadrotor.sample_plant(params, k, dtype))(jax.random.split(k_plant, 2))
    single = quadrotor.make_state(params, dtype=dtype)
    drones = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (2, *x.shape)), single).replace(
        position_m=position, quaternion_wxyz=quadrotor.quat_from_yaw(yaw), plant=plants
    )
    state = TaskState(drones=drones, step_count=jnp.zeros((), jnp.int32))
    return state, observe(params, arena, drones)


def step(params: Params, arena_name: str, state: TaskState, actions: Array) -> StepResult:
    """Advance 10 ms with actions (2, 4) in [-1, 1]; returns the next state, observations, rewards, done."""
    arena = params.arena(arena_name)
    commands = quadrotor.command_from_normalised(params, actions)
    before = state.drones
    after = quadrotor.step(params, before, commands)

    # Catch on the swept relative motion (pursuer body frame, start to end of the step).
    distance = swept_net_distance(evader_in_pursuer_frame(before), evader_in_pursuer_frame(after),
                                  arena.net_radius_m)
    catch = distance <= params.task.capture_distance_m
    crash = crashed(arena, after)
    gap = jnp.linalg.norm(after.position_m[PURSUER] - after.position_m[EVADER])
    contact = gap < 2.0 * arena.body_radius_m
    step_count = state.step_count + 1
    timeout = step_count >= params.episode_steps

    reason = jnp.select(
        [catch, crash[PURSUER] & crash[EVADER], crash[PURSUER], crash[EVADER], timeout],
        [CATCH, DOUBLE_CRASH, PURSUER_CRASH, EVADER_CRASH, TIMEOUT],
        RUNNING,
    ).astype(jnp.int32)

    r = params.reward
    end_distance = jnp.linalg.norm(after.position_m[EVADER] - net_centre(after, arena))
    rate_norm = jnp.linalg.norm(commands[:, 1:], axis=1)
    catch_f, contact_f = catch.astype(after.position_m.dtype), contact.astype(after.position_m.dtype)
    terms = {
        "catch": r.catch * catch_f * jnp.asarray([1.0, -1.0]),
        "distance": r.distance_per_m * end_distance * jnp.asarray([-1.0, 1.0]),
        "contact": -r.contact * contact_f * jnp.ones(2),
        "crash": -r.crash * crash.astype(after.position_m.dtype),
        "command": -r.body_rate_per_rad_s * rate_norm,
        "boundary": -r.boundary * boundary_penalty(params, arena, after.position_m[EVADER]) * jnp.asarray([0.0, 1.0]),
    }
    next_state = TaskState(drones=after, step_count=step_count)
    return StepResult(
        state=next_state,
        obs=observe(params, arena, after),
        critic=critic_inputs(params, arena, after, actions),
        reward=sum(terms.values()),
        reward_terms=terms,
        done=reason != RUNNING,
        reason=reason,
        net_distance_m=distance,
        commands=commands,
    )


def step_autoreset(params: Params, arena_name: str, state: TaskState, actions: Array, key: Array) -> StepResult:
    """`step`, then a fresh episode (from `key`) where this one ended; rewards and done are the step's."""
    result = step(params, arena_name, state, actions)
    fresh_state, fresh_obs = reset(params, arena_name, key, state.drones.position_m.dtype)

    def pick(new: Array, old: Array) -> Array:
        return jnp.where(result.done, new, old)

    return result.replace(
        state=jax.tree_util.tree_map(pick, fresh_state, result.state),
        obs=pick(fresh_obs, result.obs),
    )
