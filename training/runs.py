"""A training configuration's programs and a training run's checkpoint as the rest of netcatch uses them: the
environment and jitted PPO iteration of a configuration (`programs`, built once per process), a checkpoint's
configuration and TrainState (`load_run`), its actors as policies (`LearnedPolicy`), and `load_policy`, which takes a
heuristic's name or a checkpoint's path (netcatch.policy_specs adds export folders).
"""

from __future__ import annotations

import functools
import typing
from pathlib import Path

import jax
import numpy as np

from netcatch import params as params_mod
from netcatch.training import checkpoint, configs, envs, policies, ppo
from netcatch.training.configs import TrainConfig


def make_env(p: params_mod.Params, cfg: TrainConfig, arena: str) -> envs.PursuitEnv:
    """The environment of a configuration's opponent shares and stand-ins."""
    return envs.PursuitEnv(p, arena, cfg.p_heuristic_evader, cfg.p_heuristic_pursuer, cfg.p_snapshot_evader,
                           cfg.p_snapshot_pursuer, cfg.pp_demonstrations, cfg.demonstrator,
                           cfg.heuristic_weights_evader, cfg.heuristic_weights_pursuer, cfg.snapshot_weights_evader,
                           cfg.snapshot_weights_pursuer, cfg.ppo.snapshot_pool_size, cfg.caught_costs_evader_a_crash)


@functools.cache
def programs(cfg: TrainConfig, arena: str, p: params_mod.Params) -> tuple[typing.Callable, typing.Callable]:
    """`init` and the jitted `iteration` of a configuration, built once per process: every build traces and
    lowers the iteration anew (seconds), even where the persistent compilation cache then has the program."""
    init, iteration = ppo.make_train(cfg.ppo, make_env(p, cfg, arena))
    return init, jax.jit(iteration)


def load_run(path: Path, p: params_mod.Params) -> tuple[dict[str, typing.Any], TrainConfig, ppo.TrainState]:
    """A checkpoint's metadata, configuration and TrainState (shapes checked against the config)."""
    meta, _ = checkpoint.read(path)
    if meta.get("kind") != "netcatch-ppo":
        raise checkpoint.CheckpointError(f"{path}: not a netcatch PPO checkpoint")
    cfg = configs.config_from_meta(meta)
    init, _ = programs(cfg, meta["arena"], p)
    template = jax.eval_shape(init, jax.random.PRNGKey(0))
    template = jax.tree_util.tree_map(lambda s: np.zeros(s.shape, s.dtype), template)
    meta, state = checkpoint.restore(path, template)
    return meta, cfg, state


@jax.tree_util.register_pytree_node_class  # a pytree like its base (the registry is by exact type)
class LearnedPolicy(ppo.ActorPolicy):
    """A trained actor (pursuer or evader) from a checkpoint, acting deterministically: tanh(mean)."""

    def __init__(self, path: Path, role: str, p: params_mod.Params, arena_name: str) -> None:
        meta, cfg, state = load_run(path, p)
        if meta["arena"] != arena_name:
            raise checkpoint.CheckpointError(f"{path}: trained in the {meta['arena']} arena, not {arena_name} "
                                             "(observations are scaled per arena)")
        index = 0 if role == "pursuer" else 1
        super().__init__(ppo.actor_of(cfg.ppo), jax.tree_util.tree_map(lambda x: x[index], state.params["actor"]),
                         f"{path.name}:{role}")


def load_policy(spec: str, role: typing.Literal["pursuer", "evader"], params: params_mod.Params, arena_name: str,
                what: str = "checkpoint") -> policies.Policy:
    """A heuristic (or the ppa teacher) by name, or a trained checkpoint by path; `what`: the kinds of path the
    caller takes, for the message when `spec` is neither."""
    heuristic = policies.heuristic(spec, role, params, arena_name)
    if heuristic is not None:
        return heuristic
    path = Path(spec)
    if not path.is_file():
        raise policies.PolicyLoadError(f"{role} '{spec}' is neither a heuristic {policies.heuristic_names(role)} nor "
                                       f"an existing {what}")
    try:
        return LearnedPolicy(path, role, params, arena_name)
    except checkpoint.CheckpointError as err:
        raise policies.PolicyLoadError(str(err)) from None
