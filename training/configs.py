"""The training configurations of `netcatch train --config NAME` (and the base of `netcatch population` and
`netcatch exploit`), each derived from another by the fields it changes. Why each one exists, and what its runs
measured: docs/training.md, "Configurations".
"""

from __future__ import annotations

import dataclasses
import typing
from dataclasses import dataclass

from netcatch.training import checkpoint, imitation, ppo


@dataclass(frozen=True)
class TrainConfig:
    name: str
    ppo: ppo.PPOConfig
    p_heuristic_evader: float  # share of environments where the pursuer meets Hover or APF
    p_heuristic_pursuer: float  # share where the evader meets PP or FRPN
    eval_every_iterations: int  # 0: none (a best response of training/population.py is evaluated there)
    eval_episodes: int
    checkpoint_every_iterations: int
    imitation: imitation.ImitationConfig | None = None  # warm start from heuristics (None: random init)
    p_snapshot_evader: float = 0.0  # share where the pursuer meets a frozen past evader (needs a ppo pool)
    p_snapshot_pursuer: float = 0.0  # share where the evader meets a frozen past pursuer
    pp_demonstrations: str = "none"  # where PP's action is the pursuer's demonstration (envs.PP_DEMONSTRATIONS)
    demonstrator: str = "pp"  # whose action that is: pp or ppa (policies.PURSUER_TEACHERS)
    # Who among the stand-ins flies (envs.PursuitEnv): the two heuristics, and the pool's slots (() uniform).
    heuristic_weights_evader: tuple[float, ...] = (0.5, 0.5)
    heuristic_weights_pursuer: tuple[float, ...] = (0.5, 0.5)
    snapshot_weights_evader: tuple[float, ...] = ()
    snapshot_weights_pursuer: tuple[float, ...] = ()
    caught_costs_evader_a_crash: bool = False  # envs.PursuitEnv: being caught costs the evader r_crash, not r_catch
    reset_log_std_on_init: bool = False  # --init-from: the actors' log std back to log_std_init (ppo.reset_log_std)

    def to_dict(self) -> dict[str, typing.Any]:
        return dataclasses.asdict(self)

    def derive(self, **changes: typing.Any) -> TrainConfig:
        """This configuration with the named fields changed (`name` among them)."""
        return dataclasses.replace(self, **changes)


def config_from_meta(meta: dict[str, typing.Any]) -> TrainConfig:
    """The TrainConfig a checkpoint's metadata recorded (TrainConfig.to_dict; JSON gave lists for tuples)."""
    try:
        c = dict(meta["config"])
        c["ppo"] = ppo.PPOConfig(**{**c["ppo"], "hidden": tuple(c["ppo"]["hidden"])})
        c.update({k: tuple(v) for k, v in c.items() if k.endswith("_weights_evader") or k.endswith("_weights_pursuer")})
        if c.get("imitation") is not None:
            c["imitation"] = imitation.ImitationConfig(**c["imitation"])
        return TrainConfig(**c)
    except (KeyError, TypeError) as err:
        raise checkpoint.CheckpointError(f"checkpoint configuration does not match this netcatch version: {err}") \
            from None


# The seed paper's hyperparameters, pure co-evolution (no heuristic opponents).
PAPER_PPO = ppo.PPOConfig(num_envs=1024, rollout_steps=128, total_env_steps=2_000_000_000, learning_rate=5e-4,
                          gamma=0.99, gae_lambda=0.95, epochs=15, minibatches=1, clip_eps=0.2, entropy_coef=0.01,
                          value_coef=0.5, max_grad_norm=0.5, hidden=(256, 256))
PAPER = TrainConfig(name="paper", ppo=PAPER_PPO, p_heuristic_evader=0.0, p_heuristic_pursuer=0.0,
                    eval_every_iterations=500, eval_episodes=1000, checkpoint_every_iterations=100)

# Sized for 2 CPU cores: narrower networks, PPO's usual CPU epochs and minibatches, more steps in the budget, capped
# exploration noise; both actors warm-started from behaviour-cloned heuristics, a quarter of each side's
# environments against the other side's heuristics.
CPU_PPO = PAPER_PPO.replace(rollout_steps=64, total_env_steps=300_000_000, epochs=4, minibatches=4, hidden=(64, 64),
                            entropy_coef=0.0, log_std_init=-1.5, log_std_max=-1.0)
WARM_START = imitation.ImitationConfig("pp", "apf", episodes_per_pairing=1024, fit_steps=8000, batch_size=4096,
                                       learning_rate=1e-3)
CPU = PAPER.derive(name="cpu", ppo=CPU_PPO, p_heuristic_evader=0.25, p_heuristic_pursuer=0.25,
                   eval_every_iterations=100, eval_episodes=500, checkpoint_every_iterations=20, imitation=WARM_START)

# Continues a cpu run: the pursuer re-taught PP by DAgger, then anchored to PP's action against Hover and APF.
CPU_ANCHOR = CPU.derive(
    name="cpu_anchor", ppo=CPU_PPO.replace(total_env_steps=150_000_000, imitation_coef=2.0),
    p_heuristic_evader=0.4, p_heuristic_pursuer=0.2, eval_every_iterations=50, checkpoint_every_iterations=10,
    imitation=dataclasses.replace(WARM_START, evader_teacher=None, episodes_per_pairing=256, dagger_rounds=4),
    pp_demonstrations="heuristic_evaders")

# The pursuer's best response after cpu_anchor: the evader frozen as it was (the pool's one snapshot, taken at
# iteration 0, flies wherever no heuristic evader does), the pursuer anchored to PP against Hover and APF.
CPU_PURSUER_RESPONSE = CPU_ANCHOR.derive(
    name="cpu_pursuer_response",
    ppo=CPU_PPO.replace(total_env_steps=150_000_000, imitation_coef=1.0, snapshot_pool_size=1,
                        snapshot_every_iterations=1 << 30),
    p_heuristic_pursuer=0.0, p_snapshot_evader=0.6, imitation=None)

# As cpu_pursuer_response, with ppa (PP with an approach-speed profile) as the teacher, taught by DAgger first.
CPU_PPA_RESPONSE = CPU_PURSUER_RESPONSE.derive(
    name="cpu_ppa_response", ppo=CPU_PURSUER_RESPONSE.ppo.replace(total_env_steps=120_000_000),
    imitation=dataclasses.replace(CPU_ANCHOR.imitation, pursuer_teacher="ppa"), demonstrator="ppa")

# cpu_ppa_response with 2 x 128 units (--init-from a 2 x 64 run widens its networks to the same functions).
CPU_PPA_RESPONSE_WIDE = CPU_PPA_RESPONSE.derive(
    name="cpu_ppa_response_wide", ppo=CPU_PPA_RESPONSE.ppo.replace(total_env_steps=60_000_000, hidden=(128, 128)))

# The large arena in one run: DAgger for both sides, PP's anchor against Hover and APF from iteration 0.
CPU_LARGE_ANCHOR = CPU_ANCHOR.derive(
    name="cpu_large_anchor", p_heuristic_pursuer=0.25, eval_every_iterations=100, eval_episodes=300,
    imitation=dataclasses.replace(WARM_START, episodes_per_pairing=512, dagger_rounds=4))

# The PPO settings with which PPO alone improves a warm start, the evader charged r_crash when caught: the default
# of `netcatch population` and `netcatch exploit`.
CPU_BEST_RESPONSE = CPU.derive(name="cpu_best_response", caught_costs_evader_a_crash=True,
                               ppo=CPU_PPO.replace(gae_lambda=1.0, clip_value_loss=False, learning_rate=1e-4))

# A few iterations of a tiny configuration, for tests; the second with cpu_anchor's pieces (DAgger, PP
# demonstrations, the imitation loss).
SMOKE_WARM_START = dataclasses.replace(WARM_START, episodes_per_pairing=4, fit_steps=20, batch_size=256)
SMOKE = PAPER.derive(
    name="smoke", ppo=PAPER_PPO.replace(num_envs=64, rollout_steps=16, total_env_steps=64 * 16 * 4, epochs=2,
                                        minibatches=2, hidden=(32, 32), snapshot_pool_size=2,
                                        snapshot_every_iterations=1),
    p_heuristic_evader=0.25, p_heuristic_pursuer=0.25, eval_every_iterations=2, eval_episodes=16,
    checkpoint_every_iterations=2, imitation=SMOKE_WARM_START, p_snapshot_evader=0.125, p_snapshot_pursuer=0.125)
SMOKE_ANCHOR = SMOKE.derive(
    name="smoke_anchor", ppo=PAPER_PPO.replace(num_envs=64, rollout_steps=16, total_env_steps=64 * 16 * 2, epochs=2,
                                               minibatches=2, hidden=(32, 32), imitation_coef=2.0),
    p_heuristic_evader=0.5, imitation=dataclasses.replace(SMOKE_WARM_START, dagger_rounds=1),
    p_snapshot_evader=0.0, p_snapshot_pursuer=0.0, pp_demonstrations="heuristic_evaders")

CONFIGS = {c.name: c for c in (PAPER, CPU, CPU_ANCHOR, SMOKE, CPU_PURSUER_RESPONSE, CPU_PPA_RESPONSE,
                                CPU_LARGE_ANCHOR, SMOKE_ANCHOR, CPU_BEST_RESPONSE, CPU_PPA_RESPONSE_WIDE)}
