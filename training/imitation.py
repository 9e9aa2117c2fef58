"""Warm start by imitation: fit the actors' means to a heuristic's actions before PPO begins.

Beyond the paper. With the paper's sparse catch reward (+10 on a catch, 0.001 per metre per step
of shaping) a randomly initialised pursuer spends most of a 2-core budget learning not to crash
before it ever catches; the `cpu` config cannot afford the paper's 2e9 steps. Behaviour cloning of
Pure Pursuit (the pursuer) and APF (the evader) puts both actors on a flying, purposeful policy
from the first PPO iteration; PPO then improves on the heuristics (and the mixture of heuristic and
learned opponents keeps the pursuer honest against all of them).

Demonstrations: both heuristics fly whole episodes against each other's kind (the pursuer against
Hover and APF evaders, the evader against PP and FRPN pursuers), each step records (observation,
normalised action) for both roles. The fit minimises the squared error between tanh(mean) and the
heuristic's action (clipped into the open box, where tanh can reach it), with Adam over shuffled
minibatches. The log-std head is left as initialised: it sets PPO's initial exploration.
"""

from __future__ import annotations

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
    pursuer_teacher: str | None  # pp or frpn; None keeps the random initialisation
    evader_teacher: str | None  # apf or hover
    episodes_per_pairing: int  # demonstration episodes for each (pursuer, evader) pairing
    fit_steps: int  # Adam steps
    batch_size: int
    learning_rate: float


def demonstrations(params: Params, arena_name: str, pursuer_teacher: str, evader_teacher: str,
                   episodes_per_pairing: int, seed: int) -> dict[str, np.ndarray]:
    """{"pursuer": (obs (M, 24), action (M, 4)), "evader": ...} from episodes of the teachers against
    the heuristics of the other role (steps after an episode ended are not recorded)."""
    arena = params.arena(arena_name)
    teacher = {"pursuer": policies.HeuristicPolicy(pursuer_teacher, params, arena),
               "evader": policies.HeuristicPolicy(evader_teacher, params, arena)}
    pairings = ([("pursuer", teacher["pursuer"], policies.HeuristicPolicy(e, params, arena))
                 for e in policies.EVADER_HEURISTICS]
                + [("evader", policies.HeuristicPolicy(q, params, arena), teacher["evader"])
                   for q in policies.PURSUER_HEURISTICS])
    out: dict[str, list] = {"pursuer_obs": [], "pursuer_action": [], "evader_obs": [], "evader_action": []}
    for index, (role, pursuer, evader) in enumerate(pairings):
        obs, actions, alive = evaluate.record_episodes(params, arena_name, pursuer, evader, episodes_per_pairing,
                                                      seed + index)
        column = task.PURSUER if role == "pursuer" else task.EVADER
        keep = np.asarray(alive).reshape(-1)
        out[f"{role}_obs"].append(np.asarray(obs[:, :, column]).reshape(-1, task.OBS_SIZE)[keep])
        out[f"{role}_action"].append(np.asarray(actions[:, :, column]).reshape(-1, 4)[keep])
    return {k: np.concatenate(v) for k, v in out.items()}


def fit(actor: ppo.Actor, actor_params: typing.Any, obs: np.ndarray, actions: np.ndarray, cfg: ImitationConfig,
        key: Array) -> tuple[typing.Any, float]:
    """Actor parameters whose tanh(mean) fits the actions; returns them and the final mean squared error."""
    target = jnp.clip(jnp.asarray(actions, jnp.float32), -TARGET_LIMIT, TARGET_LIMIT)
    obs = jnp.asarray(obs, jnp.float32)
    optimiser = optax.adam(cfg.learning_rate)

    def loss(p: typing.Any, o: Array, a: Array) -> Array:
        mean, _ = actor.apply(p, o)
        return jnp.mean((jnp.tanh(mean) - a) ** 2)

    @jax.jit
    def run(p: typing.Any, k: Array) -> tuple[typing.Any, Array]:
        def step(carry: tuple, kk: Array) -> tuple[tuple, Array]:
            pp, opt = carry
            idx = jax.random.randint(kk, (cfg.batch_size,), 0, obs.shape[0])
            value, grads = jax.value_and_grad(loss)(pp, obs[idx], target[idx])
            updates, opt = optimiser.update(grads, opt, pp)
            return (optax.apply_updates(pp, updates), opt), value

        (p, _), losses = jax.lax.scan(step, (p, optimiser.init(p)), jax.random.split(k, cfg.fit_steps))
        return p, losses

    fitted, _ = run(actor_params, key)
    return fitted, float(loss(fitted, obs, target))


def warm_start(state: ppo.TrainState, hidden: tuple[int, ...], params: Params, arena_name: str,
               cfg: ImitationConfig, seed: int, log: typing.Callable[[str], None] = print) -> ppo.TrainState:
    """The TrainState with each taught agent's actor replaced by its fit to the teacher."""
    teachers = {"pursuer": cfg.pursuer_teacher, "evader": cfg.evader_teacher}
    if not any(teachers.values()):
        return state
    data = demonstrations(params, arena_name, cfg.pursuer_teacher or "pp", cfg.evader_teacher or "apf",
                          cfg.episodes_per_pairing, seed)
    actor = ppo.Actor(hidden)
    actors = state.params["actor"]
    for index, role in enumerate(("pursuer", "evader")):
        if teachers[role] is None:
            continue
        own = jax.tree_util.tree_map(lambda x, i=index: x[i], actors)
        fitted, mse = fit(actor, own, data[f"{role}_obs"], data[f"{role}_action"], cfg,
                          jax.random.fold_in(jax.random.PRNGKey(seed), index))
        actors = jax.tree_util.tree_map(lambda all_, new, i=index: all_.at[i].set(new), actors, fitted)
        log(f"warm start: {role} imitates {teachers[role]} on {len(data[f'{role}_obs']):,} samples, "
            f"final mse {mse:.4f}")
    return state.replace(params={**state.params, "actor": actors})
