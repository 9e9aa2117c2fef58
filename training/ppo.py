"""Competitive PPO (interception.md section 5), in the single-file functional style of PureJaxRL.

Reads top to bottom: configuration, networks (tanh-squashed Gaussian actor, critic), GAE, losses,
and `make_train`, which returns `init` and one jitted `iteration` (rollout over all environments,
GAE, epochs of minibatch updates). Every agent (the pursuer and the evader, or the single drone of
a test task) has its own actor, critic and optimiser; their parameters are stacked along a leading
agent axis and every network call is vmapped over it, so 1 and 2 agents share one code path and
all agents update every iteration. The environment is any object with the `Env` interface below.
"""

from __future__ import annotations

import dataclasses
import math
import typing
from dataclasses import dataclass

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct

Array = jax.Array
LOG_STD_MIN = -5.0


# ----------------------------------------------------------------------------------------------
# Configuration
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class PPOConfig:
    num_envs: int  # parallel environments (each holds one of every agent)
    rollout_steps: int  # steps per environment per iteration
    total_env_steps: int  # summed over environments
    learning_rate: float
    gamma: float
    gae_lambda: float
    epochs: int
    minibatches: int
    clip_eps: float
    entropy_coef: float
    value_coef: float
    max_grad_norm: float
    hidden: tuple[int, ...]  # MLP widths, actor and critic alike
    log_std_init: float = -0.5  # initial pre-tanh log std of the actor
    log_std_max: float = 1.0  # upper clip of the actor's log std
    state_independent_log_std: bool = False  # the log std one learned vector, not a head on the hidden layers
    snapshot_pool_size: int = 0  # frozen actors kept per agent (0: no pool)
    snapshot_every_iterations: int = 0  # a snapshot of the current actors every this many; 0: the pool is given
    deterministic_snapshots: bool = False  # the pool's actors fly tanh(mean), as deployed, instead of sampling
    imitation_coef: float = 0.0  # weight of the squared error to the env's demonstrations (0: pure PPO)
    clip_value_loss: bool = True  # PPO2's value clipping: each update moves V by at most clip_eps per sample
    critic_warmup_iterations: int = 0  # the first iterations of a run update the critics only (actors held)

    @property
    def steps_per_iteration(self) -> int:
        return self.num_envs * self.rollout_steps

    @property
    def iterations(self) -> int:
        return max(1, self.total_env_steps // self.steps_per_iteration)

    def replace(self, **changes: typing.Any) -> PPOConfig:
        return dataclasses.replace(self, **changes)


# ----------------------------------------------------------------------------------------------
# The environment interface PPO trains on
# ----------------------------------------------------------------------------------------------


@struct.dataclass
class EnvStep:
    state: typing.Any  # next environment state (already reset where the episode ended)
    obs: Array  # (A, obs_size) observations of the next state
    critic: Array  # (A, critic_size) critic inputs of the state the actions were taken in
    reward: Array  # (A,)
    done: Array  # () bool, episode ended on this step
    truncated: Array  # () bool, ended by the time limit (bootstrap from terminal_critic)
    terminal_critic: Array  # (A, critic_size) critic inputs of the state reached, before any reset
    learner_mask: Array  # (A,) 1 where the agent's own policy acted (0 when a heuristic or snapshot stood in)
    demonstration: Array  # (A, 4) a teacher's normalised action in the state the actions were taken in
    demonstration_weight: Array  # (A,) how much that demonstration counts (0: none)
    info: dict[str, Array]  # () per-episode outcome flags, counted where done


class Env(typing.Protocol):
    n_agents: int
    obs_size: int
    critic_size: int
    info_keys: tuple[str, ...]

    def reset(self, key: Array) -> tuple[typing.Any, Array]: ...

    def step(self, state: typing.Any, actions: Array, key: Array, frozen_actions: Array) -> EnvStep:
        """frozen_actions (K, A, 4): what each of the pool's K frozen actors does here, per agent (without a
        pool K = 1 and they are the learners' actions); the environment picks who flies."""
        ...

    def critic_inputs(self, state: typing.Any, actions: Array, frozen_actions: Array) -> Array:
        """(A, critic_size) in `state` with the actions flown there (as step chooses them from the learners' and
        frozen_actions)."""
        ...


# ----------------------------------------------------------------------------------------------
# Networks
# ----------------------------------------------------------------------------------------------


class Actor(nn.Module):
    hidden: tuple[int, ...]
    action_size: int = 4
    log_std_init: float = -0.5
    log_std_max: float = 1.0
    state_independent_log_std: bool = False  # a parameter vector "log_std" instead of the head Dense_{depth + 1}

    @nn.compact
    def __call__(self, obs: Array) -> tuple[Array, Array]:
        x = obs
        for width in self.hidden:
            x = nn.relu(nn.Dense(width, kernel_init=nn.initializers.orthogonal(math.sqrt(2)))(x))
        mean = nn.Dense(self.action_size, kernel_init=nn.initializers.orthogonal(0.01))(x)
        if self.state_independent_log_std:
            log_std = jnp.broadcast_to(self.param("log_std", nn.initializers.constant(self.log_std_init),
                                                  (self.action_size,)), mean.shape)
        else:
            log_std = nn.Dense(self.action_size, kernel_init=nn.initializers.orthogonal(0.01),
                               bias_init=nn.initializers.constant(self.log_std_init))(x)
        return mean, jnp.clip(log_std, LOG_STD_MIN, self.log_std_max)


def reset_log_std(actor_params: typing.Any, cfg: PPOConfig) -> typing.Any:
    """The actors' log std back to `cfg.log_std_init` on every input, their means untouched: the log-std head's
    kernel zero and its bias log_std_init (or the state-independent vector log_std_init). Without an entropy bonus
    PPO shrinks the std as it trains; a run continuing such a policy then hardly explores (docs/training.md)."""
    def one(path: tuple, x: typing.Any) -> np.ndarray:
        key = jax.tree_util.keystr(path)
        x = np.asarray(x)
        if cfg.state_independent_log_std and key.endswith("['log_std']"):
            return np.full_like(x, cfg.log_std_init)
        if not cfg.state_independent_log_std and f"['Dense_{len(cfg.hidden) + 1}']" in key:
            return np.full_like(x, cfg.log_std_init) if key.endswith("['bias']") else np.zeros_like(x)
        return x

    return jax.tree_util.tree_map_with_path(one, actor_params)


def actor_of(cfg: PPOConfig) -> Actor:
    """The actor module a configuration trains (every user of its weights builds it here)."""
    return Actor(cfg.hidden, log_std_init=cfg.log_std_init, log_std_max=cfg.log_std_max,
                 state_independent_log_std=cfg.state_independent_log_std)


class Critic(nn.Module):
    hidden: tuple[int, ...]

    @nn.compact
    def __call__(self, x: Array) -> Array:
        for width in self.hidden:
            x = nn.relu(nn.Dense(width, kernel_init=nn.initializers.orthogonal(math.sqrt(2)))(x))
        return nn.Dense(1, kernel_init=nn.initializers.orthogonal(1.0))(x)[..., 0]


def widen(narrow: typing.Any, wide: typing.Any, fill_new_inputs_with_zero: bool = True) -> typing.Any:
    """`narrow`'s networks (or their optimiser state) inside the wider `wide` (same depth, a fresh
    initialisation), computing the same function (Net2Net-style, Chen et al. 2016): each narrow array fills the
    leading corner of its wide counterpart, the new units keep their fresh incoming weights and biases, and every
    weight *from* a new unit is zero, so the new units add nothing until training moves those weights away from
    zero. With `fill_new_inputs_with_zero` False every new entry is zero (Adam's moments for the new weights).
    Runs once at the start of a run, on host (numpy) arrays."""
    def one(path: tuple, small: typing.Any, big: typing.Any) -> np.ndarray:
        small, big = np.asarray(small), np.asarray(big)
        if small.shape == big.shape:
            return small
        if small.ndim != big.ndim or any(a > b for a, b in zip(small.shape, big.shape, strict=True)):
            raise ValueError(f"cannot widen {jax.tree_util.keystr(path)} from {small.shape} to {big.shape}")
        out = big.copy() if fill_new_inputs_with_zero else np.zeros_like(big)
        if fill_new_inputs_with_zero and "kernel" in jax.tree_util.keystr(path):
            out[..., small.shape[-2]:, :] = 0.0  # (..., inputs, outputs): the weights from the new units
        out[tuple(slice(0, n) for n in small.shape)] = small
        return out

    return jax.tree_util.tree_map_with_path(one, narrow, wide)


@jax.tree_util.register_pytree_node_class
class ActorPolicy:
    """One agent's actor as a `policies.Policy` (deterministic: tanh of the mean), for evaluation and imitation.

    A pytree whose leaves are the weights: the episode runners take policies as arguments, so one compiled
    program serves every set of weights of an architecture (closed over, the weights would be constants of the
    program, and each checkpoint would compile its own)."""

    def __init__(self, actor: Actor, actor_params: typing.Any, name: str) -> None:
        self.actor, self.actor_params, self.name = actor, actor_params, name

    def tree_flatten(self) -> tuple[tuple[typing.Any], tuple[Actor, str]]:
        return (self.actor_params,), (self.actor, self.name)

    @classmethod
    def tree_unflatten(cls, aux: tuple[Actor, str], children: typing.Sequence[typing.Any]) -> ActorPolicy:
        policy = object.__new__(cls)
        (policy.actor, policy.name), (policy.actor_params,) = aux, children
        return policy

    def init(self, obs: Array) -> Array:
        return jnp.zeros((*obs.shape[:-1], 0), obs.dtype)

    def act(self, policy_state: Array, obs: Array, key: Array) -> tuple[Array, Array]:
        del key
        mean, _ = self.actor.apply(self.actor_params, obs)
        return policy_state, jnp.tanh(mean)


def tanh_gaussian_log_prob(pre_tanh: Array, mean: Array, log_std: Array) -> Array:
    """log density of a = tanh(u), u ~ N(mean, exp(log_std)^2), summed over action dimensions.

    The change of variables subtracts log(1 - tanh(u)^2) = 2 (log 2 - u - softplus(-2u)), written
    in u so that it stays finite where tanh(u) rounds to +-1.
    """
    z = (pre_tanh - mean) * jnp.exp(-log_std)
    gaussian = -0.5 * z**2 - log_std - 0.5 * math.log(2 * math.pi)
    correction = 2.0 * (math.log(2.0) - pre_tanh - jax.nn.softplus(-2.0 * pre_tanh))
    return jnp.sum(gaussian - correction, axis=-1)


def gaussian_entropy(log_std: Array) -> Array:
    """Entropy of the pre-tanh Gaussian (the squashed one has no closed form); the usual bonus."""
    return jnp.sum(log_std + 0.5 * math.log(2 * math.pi * math.e), axis=-1)


# ----------------------------------------------------------------------------------------------
# Advantages and losses
# ----------------------------------------------------------------------------------------------


def gae(rewards: Array, values: Array, dones: Array, truncated: Array, terminal_values: Array,
        last_value: Array, gamma: float, lam: float) -> tuple[Array, Array]:
    """Generalised advantage estimation over time (axis 0) with terminations and truncations.

    values[t] = V(s_t); last_value = V(s_T) after the last step. On a termination the next value is
    0; on a truncation (time limit) it is V of the state reached (terminal_values[t]); in both cases
    the advantage does not flow across the episode boundary. Returns (advantages, value targets).
    """
    next_values = jnp.concatenate([values[1:], last_value[None]], axis=0)
    done = dones.astype(values.dtype)
    trunc = truncated.astype(values.dtype)
    next_values = (1.0 - done) * next_values + trunc * terminal_values
    deltas = rewards + gamma * next_values - values

    def backward(carry: Array, x: tuple[Array, Array]) -> tuple[Array, Array]:
        delta, d = x
        adv = delta + gamma * lam * (1.0 - d) * carry
        return adv, adv

    _, advantages = jax.lax.scan(backward, jnp.zeros_like(last_value), (deltas, done), reverse=True)
    return advantages, advantages + values


def ppo_loss(actor_params: typing.Any, critic_params: typing.Any, actor: Actor, critic: Critic, batch: dict,
             cfg: PPOConfig) -> tuple[Array, dict[str, Array]]:
    """Clipped PPO objective + clipped value loss - entropy bonus for one agent, masked by learner_mask,
    + imitation_coef x the squared distance of tanh(mean) from the demonstrations where they count."""
    mask = batch["mask"]
    weight = mask / jnp.maximum(mask.sum(), 1.0)
    mean, log_std = actor.apply(actor_params, batch["obs"])
    log_prob = tanh_gaussian_log_prob(batch["pre_tanh"], mean, log_std)
    log_ratio = log_prob - batch["log_prob"]
    ratio = jnp.exp(log_ratio)
    adv = batch["advantage"]
    adv_mean = jnp.sum(weight * adv)
    adv = (adv - adv_mean) / (jnp.sqrt(jnp.sum(weight * (adv - adv_mean) ** 2)) + 1e-8)
    policy_loss = -jnp.minimum(ratio * adv, jnp.clip(ratio, 1.0 - cfg.clip_eps, 1.0 + cfg.clip_eps) * adv)

    value = critic.apply(critic_params, batch["critic"])
    value_loss = 0.5 * (value - batch["target"]) ** 2
    if cfg.clip_value_loss:
        value_clipped = batch["value"] + jnp.clip(value - batch["value"], -cfg.clip_eps, cfg.clip_eps)
        value_loss = jnp.maximum(value_loss, 0.5 * (value_clipped - batch["target"]) ** 2)
    entropy = gaussian_entropy(log_std)
    imitation = jnp.sum((jnp.tanh(mean) - batch["demonstration"]) ** 2, axis=-1) * batch["demonstration_weight"]

    total = jnp.sum(weight * (policy_loss + cfg.value_coef * value_loss - cfg.entropy_coef * entropy
                              + cfg.imitation_coef * imitation))
    metrics = {
        "policy_loss": jnp.sum(weight * policy_loss),
        "value_loss": jnp.sum(weight * value_loss),
        "entropy": jnp.sum(weight * entropy),
        "approx_kl": jnp.sum(weight * ((ratio - 1.0) - log_ratio)),
        "clip_fraction": jnp.sum(weight * (jnp.abs(ratio - 1.0) > cfg.clip_eps)),
        "imitation_loss": jnp.sum(weight * imitation),
    }
    return total, metrics


# ----------------------------------------------------------------------------------------------
# Training
# ----------------------------------------------------------------------------------------------


@struct.dataclass
class TrainState:
    params: dict[str, typing.Any]  # {"actor": ..., "critic": ...}, leading agent axis
    opt_state: typing.Any  # leading agent axis
    env_state: typing.Any  # leading environment axis
    obs: Array  # (N, A, obs_size)
    episode_return: Array  # (N, A) running returns of the current episodes
    episode_length: Array  # (N,)
    key: Array
    iteration: Array  # () int32; environment steps so far = iteration * cfg.steps_per_iteration
    pool: typing.Any = None  # frozen actors (past snapshots or a population's members), leading axes (K, A)
    pool_filled: typing.Any = None  # () int32 snapshots taken so far


class Learner(typing.NamedTuple):
    init: typing.Callable  # init(key) -> TrainState
    iteration: typing.Callable  # iteration(TrainState) -> (TrainState, metrics); jit it
    collect: typing.Callable  # the rollout and advantages an iteration learns from (training/diagnose.py)
    actor: Actor
    critic: Critic


def make_train(cfg: PPOConfig, env: Env) -> tuple[typing.Callable, typing.Callable]:
    """(init(key) -> TrainState, iteration(TrainState) -> (TrainState, metrics)); jit `iteration`."""
    learner = make_learner(cfg, env)
    return learner.init, learner.iteration


def make_learner(cfg: PPOConfig, env: Env) -> Learner:
    """make_train's functions, and the parts of an iteration the diagnostics look into."""
    actor, critic = actor_of(cfg), Critic(cfg.hidden)
    optimiser = optax.chain(optax.clip_by_global_norm(cfg.max_grad_norm),
                            optax.adam(cfg.learning_rate, eps=1e-5))
    n_agents, n_envs = env.n_agents, cfg.num_envs
    batch_size = cfg.num_envs * cfg.rollout_steps
    if batch_size % cfg.minibatches:
        raise ValueError(f"num_envs * rollout_steps = {batch_size} is not divisible by minibatches")
    if cfg.snapshot_every_iterations < 0:
        raise ValueError("snapshot_every_iterations must be >= 0 (0: a pool given by the caller)")

    def agents_act(params: dict, obs: Array, key: Array) -> tuple[Array, Array, Array]:
        """obs (N, A, O) -> actions, pre-tanh samples, log-probs (N, A, ...)."""
        mean, log_std = jax.vmap(actor.apply, in_axes=(0, 1), out_axes=1)(params["actor"], obs)
        pre_tanh = mean + jnp.exp(log_std) * jax.random.normal(key, mean.shape, mean.dtype)
        return jnp.tanh(pre_tanh), pre_tanh, tanh_gaussian_log_prob(pre_tanh, mean, log_std)

    def pool_actions(pool: typing.Any, obs: Array, actions: Array, key: Array) -> Array:
        """(N, K, A, 4): what every frozen actor of the pool does at obs (without a pool: the learners' actions)."""
        if pool is None:
            return actions[:, None]

        def one(actor_params: typing.Any, k: Array) -> Array:
            if cfg.deterministic_snapshots:
                mean, _ = jax.vmap(actor.apply, in_axes=(0, 1), out_axes=1)(actor_params, obs)
                return jnp.tanh(mean)
            return agents_act({"actor": actor_params}, obs, k)[0]

        return jax.vmap(one, out_axes=1)(pool, jax.random.split(key, cfg.snapshot_pool_size))

    def agents_value(params: dict, critic_in: Array) -> Array:
        """critic inputs (N, A, C) -> values (N, A)."""
        return jax.vmap(critic.apply, in_axes=(0, 1), out_axes=1)(params["critic"], critic_in)

    # Eager, not jitted: as one XLA:CPU program (jax 0.10.2) the vmapped orthogonal initialisers deadlock in its
    # thread pool (reproducible at 2 x 128 units; docs/training.md, "Known XLA:CPU issue"); eagerly they take 3 s.
    def init_agents(k_actor: Array, k_critic: Array) -> tuple[dict, typing.Any]:
        obs0 = jnp.zeros((env.obs_size,), jnp.float32)
        crit0 = jnp.zeros((env.critic_size,), jnp.float32)
        params = {
            "actor": jax.vmap(lambda k: actor.init(k, obs0))(jax.random.split(k_actor, n_agents)),
            "critic": jax.vmap(lambda k: critic.init(k, crit0))(jax.random.split(k_critic, n_agents)),
        }
        return params, jax.vmap(optimiser.init)(params)

    def init(key: Array) -> TrainState:
        """Not jittable as a whole: XLA:CPU (jax 0.10.2) deadlocks when the network initialisers and the
        batched reset share one program at >= 256 environments; as two programs both run fine."""
        k_actor, k_critic, k_env, key = jax.random.split(key, 4)
        params, opt_state = init_agents(k_actor, k_critic)
        env_state, obs = jax.jit(jax.vmap(env.reset))(jax.random.split(k_env, n_envs))
        pool, filled = None, None
        if cfg.snapshot_pool_size:
            pool = jax.tree_util.tree_map(lambda x: jnp.zeros((cfg.snapshot_pool_size, *x.shape), x.dtype),
                                          params["actor"])
            filled = jnp.zeros((), jnp.int32)
        return TrainState(
            params=params, opt_state=opt_state, env_state=env_state, obs=obs,
            episode_return=jnp.zeros((n_envs, n_agents)), episode_length=jnp.zeros(n_envs, jnp.int32),
            key=key, iteration=jnp.zeros((), jnp.int32), pool=pool, pool_filled=filled,
        )

    def rollout_step(ts: TrainState) -> tuple[TrainState, dict[str, Array]]:
        key, k_act, k_env = jax.random.split(ts.key, 3)
        actions, pre_tanh, log_prob = agents_act(ts.params, ts.obs, k_act)
        frozen = pool_actions(ts.pool, ts.obs, actions, jax.random.fold_in(k_act, 1))
        out = jax.vmap(env.step)(ts.env_state, actions, jax.random.split(k_env, n_envs), frozen)
        value = agents_value(ts.params, out.critic)
        terminal_value = agents_value(ts.params, out.terminal_critic)
        ep_return = ts.episode_return + out.reward
        ep_length = ts.episode_length + 1
        done_f = out.done.astype(jnp.float32)
        transition = {
            "obs": ts.obs, "pre_tanh": pre_tanh, "log_prob": log_prob, "value": value, "reward": out.reward,
            "done": out.done, "truncated": out.truncated, "terminal_value": terminal_value,
            "critic": out.critic, "mask": out.learner_mask,
            "demonstration": out.demonstration, "demonstration_weight": out.demonstration_weight,
            # Finished-episode statistics, summed where an episode ended on this step.
            "ended": done_f, "ended_return": done_f[:, None] * ep_return,
            "ended_length": done_f * ep_length,
            **{f"ended_{k}": done_f * v.astype(jnp.float32) for k, v in out.info.items()},
        }
        ts = ts.replace(
            env_state=out.state, obs=out.obs, key=key,
            episode_return=ep_return * (1.0 - done_f)[:, None],
            episode_length=jnp.where(out.done, 0, ep_length),
        )
        return ts, transition

    def update_minibatch(carry: tuple, batch: dict, learn_actor: Array) -> tuple[tuple, dict[str, Array]]:
        params, opt_state = carry

        def one_agent(p: dict, o: typing.Any, b: dict) -> tuple[dict, typing.Any, dict[str, Array]]:
            grad_fn = jax.grad(lambda pp: ppo_loss(pp["actor"], pp["critic"], actor, critic, b, cfg), has_aux=True)
            grads, metrics = grad_fn(p)
            # (an actor held in a critic warm-up adds nothing to the global norm the critic's gradient is clipped by)
            grads = {**grads, "actor": jax.tree_util.tree_map(lambda g: g * learn_actor, grads["actor"])}
            updates, new_o = optimiser.update(grads, o, p)
            # An agent that acted nowhere in this minibatch (every opponent a stand-in) stays exactly as it is:
            # Adam's momentum would otherwise keep moving it without a sample.
            acted = b["mask"].sum() > 0
            keep = lambda new, old: jnp.where(acted, new, old)  # noqa: E731
            new_p, new_o = jax.tree_util.tree_map(keep, optax.apply_updates(p, updates), p), \
                jax.tree_util.tree_map(keep, new_o, o)
            # During a critic warm-up the actor and its optimiser state stay as they were (the critic's advantages
            # are not worth following until it has learnt the returns of the actor it starts with).
            hold = lambda new, old: jnp.where(learn_actor, new, old)  # noqa: E731
            new_p = {**new_p, "actor": jax.tree_util.tree_map(hold, new_p["actor"], p["actor"])}
            new_o = jax.tree_util.tree_map_with_path(
                lambda path, new, old: hold(new, old) if jax.tree_util.DictKey("actor") in path else new, new_o, o)
            return new_p, new_o, metrics

        params, opt_state, metrics = jax.vmap(one_agent, in_axes=(0, 0, 1))(params, opt_state, batch)
        return (params, opt_state), metrics

    def snapshot(ts: TrainState) -> TrainState:
        """Every snapshot_every_iterations: the current actors go into the pool, into every slot the first time
        (iteration 0: the initial actors), then in place of the oldest. The environments draw which slot flies
        (envs.PursuitEnv). With snapshot_every_iterations 0 the pool stays as given (a population's members)."""
        if not cfg.snapshot_pool_size or not cfg.snapshot_every_iterations:
            return ts
        take = ts.iteration % cfg.snapshot_every_iterations == 0
        first = ts.pool_filled == 0
        slot = ts.pool_filled % cfg.snapshot_pool_size
        pool = jax.tree_util.tree_map(
            lambda p, a: jnp.where(first, jnp.broadcast_to(a, p.shape), jnp.where(take, p.at[slot].set(a), p)),
            ts.pool, ts.params["actor"])
        return ts.replace(pool=pool, pool_filled=ts.pool_filled + take.astype(jnp.int32))

    def collect(ts: TrainState) -> tuple[TrainState, dict[str, Array], dict[str, Array], Array]:
        """One rollout of every environment and its advantages: (the state after it, the batch (B, A, ...) the
        update learns from, the trajectory (T, N, ...), the key of the update's permutations)."""
        ts = snapshot(ts)
        ts, traj = jax.lax.scan(lambda t, _: rollout_step(t), ts, None, length=cfg.rollout_steps)

        # Bootstrap value of the state after the last step, with the opponents' next actions: those of whoever flies
        # each opponent there (a heuristic's or a snapshot's where one stands in for the learner).
        key, k_last, k_perm = jax.random.split(ts.key, 3)
        next_actions, _, _ = agents_act(ts.params, ts.obs, k_last)
        next_frozen = pool_actions(ts.pool, ts.obs, next_actions, jax.random.fold_in(k_last, 1))
        last_critic = jax.vmap(env.critic_inputs)(ts.env_state, next_actions, next_frozen)
        last_value = agents_value(ts.params, last_critic)
        done_ta = jnp.broadcast_to(traj["done"][..., None], traj["reward"].shape)
        trunc_ta = jnp.broadcast_to(traj["truncated"][..., None], traj["reward"].shape)
        advantage, target = gae(traj["reward"], traj["value"], done_ta, trunc_ta, traj["terminal_value"],
                                last_value, cfg.gamma, cfg.gae_lambda)

        batch = {k: traj[k] for k in ("obs", "pre_tanh", "log_prob", "value", "critic", "mask", "demonstration",
                                      "demonstration_weight")}
        batch.update(advantage=advantage, target=target)
        batch = jax.tree_util.tree_map(lambda x: x.reshape(batch_size, *x.shape[2:]), batch)  # (B, A, ...)
        return ts.replace(key=key), batch, traj, k_perm

    def iteration(ts: TrainState) -> tuple[TrainState, dict[str, Array]]:
        learn_actor = ts.iteration >= cfg.critic_warmup_iterations
        ts, batch, traj, k_perm = collect(ts)

        def epoch(carry: tuple, k: Array) -> tuple[tuple, dict[str, Array]]:
            perm = jax.random.permutation(k, batch_size)
            shuffled = jax.tree_util.tree_map(
                lambda x: x[perm].reshape(cfg.minibatches, batch_size // cfg.minibatches, *x.shape[1:]), batch)
            return jax.lax.scan(lambda c, b: update_minibatch(c, b, learn_actor), carry, shuffled)

        (params, opt_state), losses = jax.lax.scan(epoch, (ts.params, ts.opt_state),
                                                   jax.random.split(k_perm, cfg.epochs))
        ended = jnp.maximum(traj["ended"].sum(), 1.0)
        metrics = {k: v.mean(axis=(0, 1)) for k, v in losses.items()}  # per agent
        metrics.update(
            episodes=traj["ended"].sum(),
            episode_return=traj["ended_return"].sum(axis=(0, 1)) / ended,
            episode_length=traj["ended_length"].sum() / ended,
            reward_per_step=traj["reward"].mean(axis=(0, 1)),
            **{k[len("ended_"):] + "_rate": traj[k].sum() / ended for k in traj
               if k.startswith("ended_") and k not in ("ended_return", "ended_length")},
        )
        ts = ts.replace(params=params, opt_state=opt_state, iteration=ts.iteration + 1)
        return ts, metrics

    return Learner(init=init, iteration=iteration, collect=collect, actor=actor, critic=critic)
