"""Tasks in the shape PPO trains on (`ppo.Env`): the pursuit-evasion task with an opponent mixture,
and a one-drone reach task that tests that PPO really learns.

`PursuitEnv` samples per environment, at every reset, who flies the opponent (the opponent pool): with
probability `p_heuristic_evader` the pursuer meets a heuristic evader (Hover or APF), with
`p_heuristic_pursuer` the evader meets a heuristic pursuer (PP or FRPN), with `p_snapshot_evader` /
`p_snapshot_pursuer` a frozen actor of the other side from ppo.py's pool (past snapshots, or a
population's members: training/population.py), otherwise both current policies fly. Which heuristic
and which pool slot is drawn per environment too, by the `*_weights` fields (default: uniform), so
a best response meets every member of a mixture in every batch. The side a stand-in replaced has
learner_mask 0 on those steps, so it never learns from actions it did not take.

`pp_demonstrations` gives the pursuer a teacher's action as a demonstration (ppo.py adds
imitation_coef x its squared error to the loss): "heuristic_evaders" where the pursuer meets Hover or
APF, "everywhere" wherever it flies, "none" (the paper) nowhere. It anchors the pursuer to the
teacher's skill against the heuristic evaders while co-evolution improves it against the learned one.
The teacher (`demonstrator`) is Pure Pursuit or ppa, PP with an approach-speed profile (policies.py).
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
from flax import struct

from netcatch.params import Params
from netcatch.training import policies, ppo, quadrotor, task

Array = jax.Array
BOTH_LEARNED, HEURISTIC_EVADER, HEURISTIC_PURSUER, SNAPSHOT_EVADER, SNAPSHOT_PURSUER = 0, 1, 2, 3, 4
PP_DEMONSTRATIONS = ("none", "heuristic_evaders", "everywhere")
INFO_KEYS = ("catch", "pursuer_crash", "evader_crash", "double_crash", "timeout")


@struct.dataclass
class PursuitState:
    task_state: task.TaskState
    obs: Array  # (2, 24)
    mode: Array  # () int32: BOTH_LEARNED, HEURISTIC_EVADER, HEURISTIC_PURSUER, SNAPSHOT_EVADER or SNAPSHOT_PURSUER
    heuristic: Array  # () int32, which stand-in: heuristic 0 = pp / hover, 1 = frpn / apf; or the pool slot
    hover_spawn: Array  # (4,) the evader's spawn point and yaw, for the Hover heuristic


@dataclass(frozen=True)
class PursuitEnv:
    params: Params
    arena_name: str
    p_heuristic_evader: float = 0.0
    p_heuristic_pursuer: float = 0.0
    p_snapshot_evader: float = 0.0
    p_snapshot_pursuer: float = 0.0
    pp_demonstrations: str = "none"  # one of PP_DEMONSTRATIONS
    demonstrator: str = "pp"  # one of policies.PURSUER_TEACHERS
    heuristic_weights_evader: tuple[float, ...] = (0.5, 0.5)  # Hover, APF, where a heuristic flies the evader
    heuristic_weights_pursuer: tuple[float, ...] = (0.5, 0.5)  # PP, FRPN, where a heuristic flies the pursuer
    snapshot_weights_evader: tuple[float, ...] = ()  # the pool's slots, where a snapshot flies the evader (): uniform
    snapshot_weights_pursuer: tuple[float, ...] = ()
    pool_size: int = 0  # ppo.PPOConfig.snapshot_pool_size
    # The evader pays r_crash, not r_catch, when caught: the payoff (training/population.py) counts both as its loss,
    # and at r_catch = r_crash / 3 its best response trades being caught for fewer crashes (docs/training.md).
    caught_costs_evader_a_crash: bool = False
    n_agents: int = 2
    obs_size: int = task.OBS_SIZE
    critic_size: int = task.CRITIC_SIZE
    info_keys: tuple[str, ...] = INFO_KEYS

    def __post_init__(self) -> None:
        if self.pp_demonstrations not in PP_DEMONSTRATIONS:
            raise ValueError(f"pp_demonstrations '{self.pp_demonstrations}' is not one of {PP_DEMONSTRATIONS}")
        if self.demonstrator not in policies.PURSUER_TEACHERS:
            raise ValueError(f"demonstrator '{self.demonstrator}' is not one of {policies.PURSUER_TEACHERS}")
        for name in ("heuristic_weights_evader", "heuristic_weights_pursuer"):
            if len(getattr(self, name)) != 2:
                raise ValueError(f"{name} needs one weight per heuristic (2), not {getattr(self, name)}")
        for side, p, weights in (("evader", self.p_snapshot_evader, self.snapshot_weights_evader),
                                 ("pursuer", self.p_snapshot_pursuer, self.snapshot_weights_pursuer)):
            if p > 0 and not self.pool_size:
                raise ValueError(f"p_snapshot_{side} > 0 needs a pool of snapshots (pool_size > 0)")
            if weights and len(weights) != self.pool_size:
                raise ValueError(f"snapshot_weights_{side} has {len(weights)} weights for a pool of {self.pool_size}")
        if min(self.outcomes()[2]) < -1e-9:
            raise ValueError("the stand-ins' probabilities add up to more than 1")

    def outcomes(self) -> tuple[tuple[int, ...], tuple[int, ...], tuple[float, ...]]:
        """Everything an episode's reset can draw: (modes, stand-in indices, probabilities), the last one both
        learned."""
        slots = max(self.pool_size, 1)
        rows = [(HEURISTIC_EVADER, i, self.p_heuristic_evader * w / sum(self.heuristic_weights_evader))
                for i, w in enumerate(self.heuristic_weights_evader)]
        rows += [(HEURISTIC_PURSUER, i, self.p_heuristic_pursuer * w / sum(self.heuristic_weights_pursuer))
                 for i, w in enumerate(self.heuristic_weights_pursuer)]
        for mode, p, weights in ((SNAPSHOT_EVADER, self.p_snapshot_evader, self.snapshot_weights_evader),
                                 (SNAPSHOT_PURSUER, self.p_snapshot_pursuer, self.snapshot_weights_pursuer)):
            weights = weights or (1.0,) * slots
            rows += [(mode, i, p * w / sum(weights)) for i, w in enumerate(weights)]
        rows.append((BOTH_LEARNED, 0, 1.0 - sum(r[2] for r in rows)))
        modes, indices, probabilities = zip(*rows, strict=True)
        return modes, indices, probabilities

    def _episode(self, key: Array) -> PursuitState:
        k_reset, k_who = jax.random.split(key)
        state, obs = task.reset(self.params, self.arena_name, k_reset)
        modes, indices, probabilities = self.outcomes()
        # Inverse CDF of one uniform draw (an outcome of probability 0 is never drawn, unlike categorical(log 0)).
        edges = jnp.cumsum(jnp.asarray(probabilities[:-1], jnp.float32))
        pick = jnp.sum(jax.random.uniform(k_who) >= edges)
        hover = policies.HeuristicPolicy("hover", self.params, self.params.arena(self.arena_name))
        return PursuitState(task_state=state, obs=obs, mode=jnp.asarray(modes, jnp.int32)[pick],
                            heuristic=jnp.asarray(indices, jnp.int32)[pick],
                            hover_spawn=hover.init(obs[task.EVADER]))

    def reset(self, key: Array) -> tuple[PursuitState, Array]:
        s = self._episode(key)
        return s, s.obs

    def flown_actions(self, state: PursuitState, actions: Array, frozen_actions: Array) -> Array:
        """(2, 4): what each drone flies, its learner's action or the heuristic's or snapshot's standing in
        (frozen_actions (K, 2, 4): every pool slot's)."""
        heur_p, heur_e = self._heuristic_actions(state)
        m = state.mode
        frozen = frozen_actions[jnp.where((m == SNAPSHOT_EVADER) | (m == SNAPSHOT_PURSUER), state.heuristic, 0)]
        return jnp.stack([
            jnp.where(m == HEURISTIC_PURSUER, heur_p,
                      jnp.where(m == SNAPSHOT_PURSUER, frozen[task.PURSUER], actions[task.PURSUER])),
            jnp.where(m == HEURISTIC_EVADER, heur_e,
                      jnp.where(m == SNAPSHOT_EVADER, frozen[task.EVADER], actions[task.EVADER])),
        ])

    def critic_inputs(self, state: PursuitState, actions: Array, frozen_actions: Array) -> Array:
        """The critics' inputs in `state`, with the opponent's action that is flown there (a stand-in's where one
        flies the opponent, not the learner's)."""
        arena = self.params.arena(self.arena_name)
        return task.critic_inputs(self.params, arena, state.task_state.drones,
                                  self.flown_actions(state, actions, frozen_actions))

    def _heuristic_actions(self, state: PursuitState) -> tuple[Array, Array]:
        p, arena = self.params, self.params.arena(self.arena_name)
        obs_p, obs_e = state.obs[task.PURSUER], state.obs[task.EVADER]
        pursuer_cmd = jnp.where(state.heuristic == 0, policies.pure_pursuit_command(p, arena, obs_p),
                                policies.frpn_command(p, arena, obs_p))
        evader_cmd = jnp.where(state.heuristic == 0, policies.hover_command(p, arena, obs_e, state.hover_spawn),
                               policies.apf_command(p, arena, obs_e))
        return quadrotor.normalised_from_command(p, pursuer_cmd), quadrotor.normalised_from_command(p, evader_cmd)

    def _demonstrations(self, state: PursuitState, pursuer_learns: Array) -> tuple[Array, Array]:
        """The demonstrator's action for the pursuer where pp_demonstrations asks for it; none for the evader."""
        if self.pp_demonstrations == "none":
            return jnp.zeros((2, 4)), jnp.zeros(2)
        p, arena = self.params, self.params.arena(self.arena_name)
        teacher = quadrotor.normalised_from_command(p, policies.pure_pursuit_command(
            p, arena, state.obs[task.PURSUER], approach=self.demonstrator == "ppa"))
        where = state.mode == HEURISTIC_EVADER if self.pp_demonstrations == "heuristic_evaders" else pursuer_learns
        return jnp.stack([teacher, jnp.zeros(4)]), jnp.stack([where, False]).astype(jnp.float32)

    def step(self, state: PursuitState, actions: Array, key: Array, frozen_actions: Array) -> ppo.EnvStep:
        actions = self.flown_actions(state, actions, frozen_actions)
        m = state.mode
        pursuer_learns = (m != HEURISTIC_PURSUER) & (m != SNAPSHOT_PURSUER)
        evader_learns = (m != HEURISTIC_EVADER) & (m != SNAPSHOT_EVADER)
        demonstration, demonstration_weight = self._demonstrations(state, pursuer_learns)
        result = task.step(self.params, self.arena_name, state.task_state, actions)
        fresh = self._episode(key)
        running = state.replace(task_state=result.state, obs=result.obs)
        next_state = jax.tree_util.tree_map(lambda a, b: jnp.where(result.done, a, b), fresh, running)
        reason = result.reason
        reward = result.reward
        if self.caught_costs_evader_a_crash:
            r = self.params.reward
            reward = reward - jnp.asarray([0.0, r.crash - r.catch]) * (reason == task.CATCH)
        return ppo.EnvStep(
            state=next_state,
            obs=next_state.obs,
            critic=task.critic_inputs(self.params, self.params.arena(self.arena_name), state.task_state.drones,
                                      actions),
            reward=reward,
            done=result.done,
            truncated=reason == task.TIMEOUT,
            terminal_critic=result.critic,
            learner_mask=jnp.stack([pursuer_learns, evader_learns]).astype(jnp.float32),
            demonstration=demonstration, demonstration_weight=demonstration_weight,
            info={name: reason == task.DONE_REASONS.index(name) for name in INFO_KEYS},
        )


# ----------------------------------------------------------------------------------------------
# Reach: one drone flies to a random point (a small task on which learning must show quickly)
# ----------------------------------------------------------------------------------------------


@struct.dataclass
class ReachState:
    drone: quadrotor.QuadState
    target_m: Array  # (3,)
    step_count: Array  # () int32


@dataclass(frozen=True)
class ReachEnv:
    params: Params
    episode_steps: int = 200
    box_half_m: float = 3.0
    n_agents: int = 1
    obs_size: int = 15
    critic_size: int = 15
    info_keys: tuple[str, ...] = ("crash", "timeout")

    def _observe(self, drone: quadrotor.QuadState, target: Array) -> Array:
        rot = quadrotor.quat_to_rotmat(drone.quaternion_wxyz).reshape(9)
        return jnp.clip(jnp.concatenate([(target - drone.position_m) / self.box_half_m,
                                         drone.velocity_m_s / 4.0, rot]), -5.0, 5.0)[None]

    def reset(self, key: Array) -> tuple[ReachState, Array]:
        k_target, k_yaw = jax.random.split(key)
        drone = quadrotor.make_state(self.params, quaternion_wxyz=quadrotor.quat_from_yaw(
            jax.random.uniform(k_yaw, (), minval=-0.5, maxval=0.5)))
        target = jax.random.uniform(k_target, (3,), minval=-1.5, maxval=1.5)
        state = ReachState(drone=drone, target_m=target, step_count=jnp.zeros((), jnp.int32))
        return state, self._observe(drone, target)

    def critic_inputs(self, state: ReachState, actions: Array, frozen_actions: Array) -> Array:
        del actions, frozen_actions
        return self._observe(state.drone, state.target_m)

    def step(self, state: ReachState, actions: Array, key: Array, frozen_actions: Array) -> ppo.EnvStep:
        del frozen_actions  # one agent, no opponent
        command = quadrotor.command_from_normalised(self.params, actions[0])
        drone = quadrotor.step(self.params, state.drone, command)
        distance = jnp.linalg.norm(state.target_m - drone.position_m)
        crash = jnp.any(jnp.abs(drone.position_m) > self.box_half_m) | ~jnp.all(jnp.isfinite(drone.position_m))
        count = state.step_count + 1
        timeout = (count >= self.episode_steps) & ~crash
        done = crash | timeout
        reward = (1.0 - 0.5 * jnp.minimum(distance, 2.0) - 10.0 * crash)[None]
        terminal_obs = self._observe(drone, state.target_m)
        fresh, fresh_obs = self.reset(key)
        running = ReachState(drone=drone, target_m=state.target_m, step_count=count)
        next_state = jax.tree_util.tree_map(lambda a, b: jnp.where(done, a, b), fresh, running)
        return ppo.EnvStep(
            state=next_state, obs=jnp.where(done, fresh_obs, terminal_obs),
            critic=self._observe(state.drone, state.target_m), reward=reward, done=done, truncated=timeout,
            terminal_critic=terminal_obs, learner_mask=jnp.ones(1), demonstration=jnp.zeros((1, 4)),
            demonstration_weight=jnp.zeros(1), info={"crash": crash, "timeout": timeout},
        )
