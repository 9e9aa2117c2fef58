"""Warm start by imitation: fit the actors' means to a heuristic's actions before PPO begins.

Beyond the paper. With the paper's sparse catch reward (+10 on a catch, 0.001 per metre per step
of shaping) a randomly initialised pursuer spends most of a 2-core budget learning not to crash
before it ever catches; the `cpu` config cannot afford the paper's 2e9 steps. Behaviour cloning of
Pure Pursuit (the pursuer) and APF (the evader) puts both actors on a flying, purposeful policy
from the first PPO iteration; PPO then improves on the heuristics (and the mixture of heuristic and
learned opponents keeps the pursuer honest against all of them).

Demonstrations: the teacher flies whole episodes against the other role's heuristics (the pursuer
against Hover and APF, the evader against PP and FRPN), each step records (observation, normalised
action). With `dagger_rounds` > 0 (DAgger, Ross et al. 2011) the fitted student then flies itself,
against the same heuristics and the other role's current actor, the teacher labels the states the
student reached, and the student is refitted on everything gathered so far: plain cloning only sees
the teacher's states and drifts off them in closed loop (measured: the cloned PP caught 67 % of APF
episodes, after 4 DAgger rounds 72 %, PP itself 74 %). DAgger needs a teacher whose action follows
from the observation alone (pp, frpn, apf; Hover also needs its spawn point).

The fit minimises the squared error between tanh(mean) and the teacher's action (clipped into the
open box, where tanh can reach it), with Adam over shuffled minibatches. The log-std head is left as
initialised: it sets PPO's initial exploration.
"""

from __future__ import annotations

import functools
import typing
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np
import optax

from netcatch.params import Params
from netcatch.training import evaluate, policies, ppo, task

Array = jax.Array
TARGET_LIMIT = 0.995  # |action| targets clipped here: tanh(mean) never reaches +-1


@dataclass(frozen=True)
class ImitationConfig:
    pursuer_teacher: str | None  # pp, frpn or ppa (policies.py); None keeps the random initialisation
    evader_teacher: str | None  # apf or hover
    episodes_per_pairing: int  # demonstration episodes for each (pursuer, evader) pairing
    fit_steps: int  # Adam steps
    batch_size: int
    learning_rate: float
    dagger_rounds: int = 0  # rounds in which the student flies and the teacher labels its states


def record_role(params: Params, arena_name: str, role: str, flyer: policies.Policy,
                opponents: typing.Sequence[policies.Policy], episodes: int, seed: int
                ) -> tuple[np.ndarray, np.ndarray]:
    """(observations (M, 24), actions taken (M, 4)) of `role` while `flyer` flies it against each opponent
    for `episodes` episodes (steps after an episode ended are not recorded)."""
    column = task.PURSUER if role == "pursuer" else task.EVADER
    observations, actions = [], []
    for index, opponent in enumerate(opponents):
        pursuer, evader = (flyer, opponent) if role == "pursuer" else (opponent, flyer)
        obs, acts, alive = evaluate.record_episodes(params, arena_name, pursuer, evader, episodes, seed + index)
        keep = np.asarray(alive).reshape(-1)
        observations.append(np.asarray(obs[:, :, column]).reshape(-1, task.OBS_SIZE)[keep])
        actions.append(np.asarray(acts[:, :, column]).reshape(-1, 4)[keep])
    return np.concatenate(observations), np.concatenate(actions)


def teacher_actions(teacher: policies.HeuristicPolicy, obs: np.ndarray, chunk: int = 65536) -> np.ndarray:
    """What a stateless heuristic does at each observation (its DAgger labels)."""
    if teacher.name == "hover":
        raise ValueError("Hover cannot label a student's states (its action needs the spawn point): "
                         "DAgger needs a pp, frpn or apf teacher")
    act = jax.jit(lambda o: teacher.act(teacher.init(o), o, jax.random.PRNGKey(0))[1])
    return np.concatenate([np.asarray(act(jnp.asarray(obs[i:i + chunk]))) for i in range(0, len(obs), chunk)])


@functools.cache
def _fit_program(actor: ppo.Actor, cfg: ImitationConfig) -> tuple[typing.Callable, typing.Callable]:
    """(loss(params, obs, target), run(params, key, obs, target) -> (fitted, losses)), jitted once per process;
    the samples are arguments (closed over, they would be constants of the program, compiled again for each set)."""
    optimiser = optax.adam(cfg.learning_rate)

    def loss(p: typing.Any, o: Array, a: Array) -> Array:
        mean, _ = actor.apply(p, o)
        return jnp.mean((jnp.tanh(mean) - a) ** 2)

    @jax.jit
    def run(p: typing.Any, k: Array, obs: Array, target: Array) -> tuple[typing.Any, Array]:
        def step(carry: tuple, kk: Array) -> tuple[tuple, Array]:
            pp, opt = carry
            idx = jax.random.randint(kk, (cfg.batch_size,), 0, obs.shape[0])
            value, grads = jax.value_and_grad(loss)(pp, obs[idx], target[idx])
            updates, opt = optimiser.update(grads, opt, pp)
            return (optax.apply_updates(pp, updates), opt), value

        (p, _), losses = jax.lax.scan(step, (p, optimiser.init(p)), jax.random.split(k, cfg.fit_steps))
        return p, losses

    return jax.jit(loss), run


def fit(actor: ppo.Actor, actor_params: typing.Any, obs: np.ndarray, actions: np.ndarray, cfg: ImitationConfig,
        key: Array) -> tuple[typing.Any, float]:
    """Actor parameters whose tanh(mean) fits the actions; returns them and the final mean squared error."""
    target = jnp.clip(jnp.asarray(actions, jnp.float32), -TARGET_LIMIT, TARGET_LIMIT)
    obs = jnp.asarray(obs, jnp.float32)
    loss, run = _fit_program(actor, cfg)
    fitted, _ = run(actor_params, key, obs, target)
    return fitted, float(loss(fitted, obs, target))


def warm_start(state: ppo.TrainState, actor: ppo.Actor, params: Params, arena_name: str,
               cfg: ImitationConfig, seed: int, log: typing.Callable[[str], None] = print) -> ppo.TrainState:
    """The TrainState with each taught agent's actor replaced by its fit to the teacher (refitted over
    cfg.dagger_rounds rounds of DAgger), starting from the actor the state holds."""
    arena = params.arena(arena_name)
    actors = state.params["actor"]
    for index, (role, teacher_name, opponent_names) in enumerate((
            ("pursuer", cfg.pursuer_teacher, policies.EVADER_HEURISTICS),
            ("evader", cfg.evader_teacher, policies.PURSUER_HEURISTICS))):
        if teacher_name is None:
            continue
        teacher = policies.HeuristicPolicy(teacher_name, params, arena)
        opponents = [policies.HeuristicPolicy(name, params, arena) for name in opponent_names]
        other_actor = ppo.ActorPolicy(actor, jax.tree_util.tree_map(lambda x, i=1 - index: x[i], actors), "current")
        student = jax.tree_util.tree_map(lambda x, i=index: x[i], actors)
        key = jax.random.fold_in(jax.random.PRNGKey(seed), index)
        obs, labels = record_role(params, arena_name, role, teacher, opponents, cfg.episodes_per_pairing,
                                  seed + 10 * index)
        for round_ in range(cfg.dagger_rounds + 1):
            if round_:
                flown, _ = record_role(params, arena_name, role, ppo.ActorPolicy(actor, student, "student"),
                                       [*opponents, other_actor], cfg.episodes_per_pairing,
                                       seed + 100 * round_ + 10 * index)
                obs, labels = np.concatenate([obs, flown]), np.concatenate([labels, teacher_actions(teacher, flown)])
            student, mse = fit(actor, student, obs, labels, cfg, jax.random.fold_in(key, round_))
            log(f"warm start: {role} imitates {teacher_name}" + (f", DAgger round {round_}" if round_ else "")
                + f" on {len(obs):,} samples, final mse {mse:.4f}")
        actors = jax.tree_util.tree_map(lambda all_, new, i=index: jnp.asarray(all_).at[i].set(new),
                                        actors, student)
    return state.replace(params={**state.params, "actor": actors})
