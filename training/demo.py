"""`netcatch demo`: the SE(3) controller flies the flight model through waypoints (closed loop).

The stand-in for `make run` until the ground station exists: it exercises the parameter file, the
1 kHz model with its command delay, and the controller, and prints the tracking error per leg.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

from netcatch import params as params_mod

# A 2 m square with climbs and 90-degree yaw turns, then back to the start. Yaw steps stay below
# 180 degrees: Lee's attitude error vanishes for a half-turn error and flips the sign of the tilt
# correction beyond 90 degrees, so references with large yaw jumps must be slewed by the caller.
WAYPOINTS_M = ((0.0, 0.0, 1.5), (2.0, 0.0, 1.5), (2.0, 2.0, 2.0), (0.0, 2.0, 1.5), (0.0, 0.0, 1.0))
YAWS_RAD = (0.0, 0.0, math.pi / 2, math.pi, math.pi / 2)
ARRIVAL_RADIUS_M = 0.05


def fly(params: params_mod.Params, waypoints: np.ndarray, yaws: np.ndarray, hold_s: float,
        delay_s: float | None) -> tuple[np.ndarray, np.ndarray]:
    """Closed loop at 100 Hz; returns (positions (T, 3), reference positions (T, 3))."""
    import jax
    import jax.numpy as jnp

    from netcatch.training import quadrotor, se3

    steps_per_leg = round(hold_s / params.dt_env_s)
    ref_pos = jnp.repeat(jnp.asarray(waypoints, jnp.float32), steps_per_leg, axis=0)
    ref_yaw = jnp.repeat(jnp.asarray(yaws, jnp.float32), steps_per_leg)
    start = quadrotor.make_state(params, position_m=waypoints[0] - np.array([0.0, 0.0, 1.0]),
                                 plant=quadrotor.nominal_plant(params, delay_s=delay_s))

    @jax.jit
    def run(state: quadrotor.QuadState) -> jax.Array:
        def body(s: quadrotor.QuadState, ref: tuple[jax.Array, jax.Array]) -> tuple[quadrotor.QuadState, jax.Array]:
            cmd = se3.command(params, s, se3.reference(position_m=ref[0], yaw_rad=ref[1]))
            s = quadrotor.step(params, s, cmd)
            return s, s.position_m

        return jax.lax.scan(body, state, (ref_pos, ref_yaw))[1]

    return np.asarray(run(start)), np.asarray(ref_pos)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="netcatch demo", description=__doc__.split("\n\n")[0])
    parser.add_argument("--hold-s", type=float, default=3.0, help="time per waypoint (default 3 s)")
    parser.add_argument("--delay-ms", type=float, default=None, help="command delay (default: parameter file)")
    parser.add_argument("--params", type=Path, default=None, help="parameter file (default: params.toml)")
    args = parser.parse_args(argv)
    try:
        p = params_mod.load(args.params)
        delay_s = None if args.delay_ms is None else args.delay_ms * 1e-3
        pos, ref = fly(p, np.asarray(WAYPOINTS_M), np.asarray(YAWS_RAD), args.hold_s, delay_s)
    except (params_mod.ParamsError, ValueError) as err:
        print(f"netcatch demo: error: {err}", file=sys.stderr)
        return 2
    delay_ms = (p.delay.command_delay_s * 1e3) if args.delay_ms is None else args.delay_ms
    print(f"SE(3) controller, {len(WAYPOINTS_M)} waypoints, {args.hold_s:.1f} s each, "
          f"command delay {delay_ms:.0f} ms, 1 kHz model")
    print(f"{'leg':>3} {'waypoint (m)':>22} {'arrive <5cm (s)':>16} {'overshoot (m)':>14} {'final err (mm)':>15}")
    n = len(pos) // len(WAYPOINTS_M)
    worst_final = 0.0
    for leg in range(len(WAYPOINTS_M)):
        seg, target = pos[leg * n:(leg + 1) * n], np.asarray(WAYPOINTS_M[leg])
        err = np.linalg.norm(seg - target, axis=1)
        inside = np.nonzero(err < ARRIVAL_RADIUS_M)[0]
        arrive = f"{(inside[0] + 1) * p.dt_env_s:.2f}" if inside.size else "never"
        prev = pos[leg * n - 1] if leg else pos[0]
        direction = target - prev
        dist = np.linalg.norm(direction)
        along = (seg - target) @ (direction / dist) if dist > 1e-6 else np.zeros(len(seg))
        worst_final = max(worst_final, err[-1])
        print(f"{leg:>3} {np.array2string(target, precision=1):>22} {arrive:>16} "
              f"{max(0.0, along.max()):>14.3f} {1e3 * err[-1]:>15.1f}")
    rms = float(np.sqrt(np.mean(np.sum((pos - ref) ** 2, axis=1))))
    print(f"RMS distance to the active waypoint over the flight: {rms:.3f} m; worst final error "
          f"{1e3 * worst_final:.1f} mm")
    if not np.all(np.isfinite(pos)):
        print("netcatch demo: error: the state became non-finite", file=sys.stderr)
        return 1
    return 0
