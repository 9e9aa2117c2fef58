"""Next-state prediction error (interception.md section 8, the paper's sim-to-real analysis).

From a log of states at 100 Hz and the commands sent, predict every next state with the simulator from
the logged state and command (the delay line rebuilt from the commands logged before it) and report
the RMSE of position and velocity, split into the horizontal (norm of the x, y error) and vertical
parts. Applied to a C SIL trajectory with the JAX model as predictor it must be essentially zero (the
two engines are one model); applied to lab logs it measures the sim-to-real gap (paper, 10 ms steps:
position 0.009 m xy, 0.003 m z; velocity 0.070 m/s xy, 0.040 m/s z).

`netcatch sim rmse --log CSV [--drone pursuer|evader]` reads a `netcatch sil --trajectories` CSV.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from netcatch import params as params_mod

PAPER = {"position_xy_m": 0.009, "position_z_m": 0.003, "velocity_xy_m_s": 0.070, "velocity_z_m_s": 0.040}
Log = tuple[np.ndarray, np.ndarray]  # states (T, 17) [p v q w motors], commands (T, 4) issued from each state


def log_from_sil(trajectory: np.ndarray, drone: str = "pursuer") -> Log:
    """One drone's (states, commands) from a SIL trajectory array (T, 42)."""
    offset = 0 if drone == "pursuer" else 17
    cmd = 34 if drone == "pursuer" else 38
    return trajectory[:, offset:offset + 17], trajectory[:, cmd:cmd + 4]


def next_state_rmse(params: params_mod.Params, logs: list[Log]) -> dict[str, float]:
    """RMSE over logs of 10 ms steps (states and the command issued from each)."""
    inner = params.sim.inner_steps_per_env_step
    history_env_steps = -(-params.max_command_delay_steps // inner)
    hover = np.array([params.sim.gravity_m_s2, 0.0, 0.0, 0.0])
    starts, cmds, histories, targets = [], [], [], []
    for states, commands in logs:
        padded = np.concatenate([np.tile(hover, (history_env_steps, 1)), commands[:-1]])
        for t in range(len(states) - 1):
            past = padded[t:t + history_env_steps]  # commands issued in the steps before t, oldest first
            histories.append(np.repeat(past, inner, axis=0)[-params.max_command_delay_steps:])
            starts.append(states[t])
            cmds.append(commands[t])
            targets.append(states[t + 1])
    if not starts:
        raise ValueError("the log has fewer than two states")
    return predicted_rmse(params, np.asarray(starts), np.asarray(histories), np.asarray(cmds), np.asarray(targets))


def predicted_rmse(params: params_mod.Params, starts: np.ndarray, histories: np.ndarray, commands: np.ndarray,
                   targets: np.ndarray) -> dict[str, float]:
    """RMSE of the JAX model's 10 ms predictions from starts (N, 17) with their delay lines (N, D_max, 4): the
    commands of the last D_max inner steps, oldest first) and commands (N, 4) against targets (N, 17)."""
    import jax
    import jax.numpy as jnp

    from netcatch.training import quadrotor

    low, high = (np.asarray(v) for v in quadrotor.action_low_high(params))
    histories = np.clip(histories, low, high)

    def predict(s: jax.Array, hist: jax.Array, cmd: jax.Array) -> jax.Array:
        state = quadrotor.make_state(params, position_m=s[0:3], velocity_m_s=s[3:6], quaternion_wxyz=s[6:10],
                                     body_rate_rad_s=s[10:13], motor_speed_rad_s=s[13:17])
        state = state.replace(command_history=hist)
        nxt = quadrotor.step(params, state, cmd)
        return jnp.concatenate([nxt.position_m, nxt.velocity_m_s])

    f32 = jnp.float32
    pred = np.asarray(jax.jit(jax.vmap(predict))(jnp.asarray(starts, f32), jnp.asarray(histories, f32),
                                                   jnp.asarray(commands, f32)), np.float64)
    err_p, err_v = pred[:, :3] - targets[:, :3], pred[:, 3:6] - targets[:, 3:6]

    def rms(x: np.ndarray) -> float:
        return float(np.sqrt(np.mean(np.sum(x * x, axis=1))))

    return {"samples": len(starts), "position_xy_m": rms(err_p[:, :2]), "position_z_m": rms(err_p[:, 2:]),
            "velocity_xy_m_s": rms(err_v[:, :2]), "velocity_z_m_s": rms(err_v[:, 2:])}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="netcatch sim rmse", description=__doc__.split("\n\n")[0],
                                     epilog=__doc__.split("\n\n", 1)[1],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--log", type=Path, nargs="+", required=True, help="trajectory CSV(s) from netcatch sil")
    parser.add_argument("--drone", choices=("pursuer", "evader"), default="pursuer")
    args = parser.parse_args(argv)
    p = params_mod.load(None)
    logs = []
    for path in args.log:
        try:
            data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
        except (OSError, ValueError) as err:
            print(f"netcatch sim rmse: error: {path}: {err}", file=sys.stderr)
            return 2
        if data.shape[1] != 43:
            print(f"netcatch sim rmse: error: {path}: expected 43 columns (t + 42), got {data.shape[1]}",
                  file=sys.stderr)
            return 2
        logs.append(log_from_sil(data[:, 1:], args.drone))
    result = next_state_rmse(p, logs)
    print(f"next-state RMSE over {result['samples']} steps of 10 ms (paper's real flights in brackets):")
    for key, paper in PAPER.items():
        print(f"  {key:16s} {result[key]:.3e}  ({paper})")
    return 0
