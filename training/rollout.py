"""`netcatch sim rollout`: replay a command sequence through the flight model.

INIT.json: {"p": [x, y, z], "v": [...], "q": [w, x, y, z], "w": [...], "motors": [m1, m2, m3, m4]},
every field optional (hover at the origin by default). CMDS.csv: columns t,c,wx,wy,wz, one row per
10 ms step, the command issued from time t. TRAJ.csv: columns TRAJ_COLUMNS, the initial state at
t = 0 and then the state after every 10 ms step. The C simulator offers the same interface.
"""

from __future__ import annotations

# JAX is imported inside the functions that need it: `--help`, argument errors and `--engine c` (float32) run
# without loading it.
import argparse
import csv
import io
import json
import math
import sys
import typing
from pathlib import Path

import numpy as np

from netcatch import params as params_mod
from netcatch.layout import OutputPathError, check_output_file, write_atomic
from netcatch.sim_c import bindings

COMMAND_COLUMNS = ("t", "c", "wx", "wy", "wz")
TRAJ_COLUMNS = ("t", "px", "py", "pz", "vx", "vy", "vz", "qw", "qx", "qy", "qz",
                "wx", "wy", "wz", "m1", "m2", "m3", "m4")
INIT_FIELDS = {"p": 3, "v": 3, "q": 4, "w": 3, "motors": 4}
QUATERNION_NORM_TOLERANCE = 1e-6
# The full scale of a flight controller's gyroscope (2000 deg/s, the MPU-6000 / BMI270 / ICM-42688 class): a body
# rate beyond it is neither something the vehicle reaches in flight nor something its board could have measured.
BODY_RATE_LIMIT_RAD_S = math.radians(2000.0)


class RolloutInputError(ValueError):
    """An INIT.json or CMDS.csv that cannot be used; the message names the file and the problem."""


def load_init(path: Path) -> dict[str, list[float]]:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except OSError as err:
        raise RolloutInputError(f"{path}: cannot read: {err.strerror}") from None
    except json.JSONDecodeError as err:
        raise RolloutInputError(f"{path}: not valid JSON: {err}") from None
    if not isinstance(data, dict):
        raise RolloutInputError(f"{path}: expected a JSON object with fields {sorted(INIT_FIELDS)}")
    unknown = sorted(set(data) - set(INIT_FIELDS))
    if unknown:
        raise RolloutInputError(f"{path}: unknown field(s) {unknown}; allowed: {sorted(INIT_FIELDS)}")
    init = {}
    for name, size in INIT_FIELDS.items():
        if name not in data:
            continue
        value = data[name]
        ok = isinstance(value, list) and len(value) == size and all(
            isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in value
        )
        if not ok:
            raise RolloutInputError(f"{path}: field '{name}' must be a list of {size} finite numbers")
        init[name] = [float(x) for x in value]
    if "q" in init:
        norm = math.sqrt(sum(x * x for x in init["q"]))
        if abs(norm - 1.0) > QUATERNION_NORM_TOLERANCE:
            raise RolloutInputError(f"{path}: quaternion 'q' has norm {norm:.9f}, expected 1 (w, x, y, z)")
    return init


def check_init_range(params: params_mod.Params, init: dict[str, list[float]], path: Path) -> None:
    """Refuse an initial state the vehicle cannot be in (the model is only valid where a vehicle can fly): farther
    than firmware.position_limit_m from the origin, faster than firmware.velocity_limit_m_s, a body rate beyond
    BODY_RATE_LIMIT_RAD_S, motor speeds outside [motor.speed_min_rad_s, motor.speed_max_rad_s]."""
    fw, motor = params.firmware, params.motor

    def norm(name: str) -> float:
        return math.sqrt(sum(x * x for x in init[name]))

    if "p" in init and norm("p") > fw.position_limit_m:
        raise RolloutInputError(f"{path}: position 'p' is {norm('p'):.6g} m from the origin, beyond "
                                f"firmware.position_limit_m = {fw.position_limit_m:g} m")
    if "v" in init and norm("v") > fw.velocity_limit_m_s:
        raise RolloutInputError(f"{path}: speed |v| = {norm('v'):.6g} m/s is beyond what the vehicle can reach "
                                f"(firmware.velocity_limit_m_s = {fw.velocity_limit_m_s:g} m/s)")
    if "w" in init and norm("w") > BODY_RATE_LIMIT_RAD_S:
        raise RolloutInputError(f"{path}: body rate |w| = {norm('w'):.6g} rad/s is beyond what the vehicle can reach "
                                f"or its gyro measure ({BODY_RATE_LIMIT_RAD_S:.1f} rad/s = 2000 deg/s)")
    if "motors" in init and not all(motor.speed_min_rad_s <= x <= motor.speed_max_rad_s for x in init["motors"]):
        raise RolloutInputError(f"{path}: motor speeds {init['motors']} rad/s outside [{motor.speed_min_rad_s:g}, "
                                f"{motor.speed_max_rad_s:g}] rad/s (motor.speed_min_rad_s, motor.speed_max_rad_s)")


def delay_from_ms(params: params_mod.Params, delay_ms: float | None) -> float | None:
    """--delay-ms as seconds, refused unless it is a whole number of inner steps within the delay line."""
    if delay_ms is None:
        return None
    step_ms = params.sim.dt_inner_s * 1e3
    if not math.isfinite(delay_ms) or delay_ms < 0.0:
        raise RolloutInputError(f"--delay-ms {delay_ms:g}: a delay is a finite number of milliseconds, 0 or more")
    steps = delay_ms / step_ms
    if abs(steps - round(steps)) > 1e-9 * max(1.0, steps):
        below, above = math.floor(steps) * step_ms, math.ceil(steps) * step_ms
        raise RolloutInputError(f"--delay-ms {delay_ms:g}: not a whole number of the {step_ms:g} ms inner steps (the "
                                f"delay line holds whole steps; {below:g} or {above:g} ms would be)")
    if round(steps) > params.max_command_delay_steps:
        raise RolloutInputError(f"--delay-ms {delay_ms:g}: command delay outside [0, "
                                f"{params.delay.max_command_delay_s * 1e3:g}] ms (delay.max_command_delay_s)")
    return round(steps) * params.sim.dt_inner_s


def first_non_finite(traj: np.ndarray) -> int | None:
    """The first trajectory row with a NaN or an infinity, or None."""
    bad = np.flatnonzero(~np.all(np.isfinite(traj), axis=1))
    return int(bad[0]) if bad.size else None


def load_commands(path: Path, dt_env_s: float) -> np.ndarray:
    """Rows [t, c, wx, wy, wz] as float64; t must advance by exactly one 10 ms step per row."""
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as err:
        raise RolloutInputError(f"{path}: cannot read: {err.strerror}") from None
    reader = csv.reader(io.StringIO(text))
    header = next(reader, None)
    if header is None or tuple(h.strip() for h in header) != COMMAND_COLUMNS:
        raise RolloutInputError(f"{path}: first line must be the header {','.join(COMMAND_COLUMNS)}, got {header}")
    rows = []
    for line_no, row in enumerate(reader, start=2):
        if not row:
            continue
        if len(row) != len(COMMAND_COLUMNS):
            raise RolloutInputError(f"{path}:{line_no}: expected {len(COMMAND_COLUMNS)} values, got {len(row)}")
        try:
            values = [float(x) for x in row]
        except ValueError:
            raise RolloutInputError(f"{path}:{line_no}: not a number in {row}") from None
        if not all(math.isfinite(x) for x in values):
            raise RolloutInputError(f"{path}:{line_no}: non-finite value in {row}")
        expected_t = len(rows) * dt_env_s
        if abs(values[0] - expected_t) > 1e-6:
            raise RolloutInputError(
                f"{path}:{line_no}: t = {values[0]} but row {len(rows)} must be at t = {expected_t:.3f} s"
                f" (one row per {dt_env_s * 1e3:.0f} ms step)"
            )
        rows.append(values)
    if not rows:
        raise RolloutInputError(f"{path}: no command rows")
    return np.asarray(rows, dtype=np.float64)


def rollout(params: params_mod.Params, init: dict[str, list[float]], commands: np.ndarray,
            delay_s: float | None, float64: bool) -> np.ndarray:
    """Trajectory rows (t + 17 state values) at t = 0 and after each step, as float64."""
    import jax
    import jax.numpy as jnp

    from netcatch.training import precision, quadrotor

    dtype = precision.model_dtype(float64)
    state = quadrotor.make_state(
        params,
        position_m=init.get("p"),
        velocity_m_s=init.get("v"),
        quaternion_wxyz=init.get("q"),
        body_rate_rad_s=init.get("w"),
        motor_speed_rad_s=init.get("motors"),
        plant=quadrotor.nominal_plant(params, dtype, delay_s=delay_s),
        dtype=dtype,
    )

    def flat(s: quadrotor.QuadState) -> jax.Array:
        return jnp.concatenate([s.position_m, s.velocity_m_s, s.quaternion_wxyz, s.body_rate_rad_s,
                                s.motor_speed_rad_s])

    @jax.jit
    def run(state: quadrotor.QuadState, cmds: jax.Array) -> jax.Array:
        def body(s: quadrotor.QuadState, cmd: jax.Array) -> tuple[quadrotor.QuadState, jax.Array]:
            s = quadrotor.step(params, s, cmd)
            return s, flat(s)

        _, traj = jax.lax.scan(body, state, cmds)
        return jnp.concatenate([flat(state)[None], traj])

    states = np.asarray(run(state, jnp.asarray(commands[:, 1:], dtype)), dtype=np.float64)
    times = np.arange(len(states), dtype=np.float64) * params.dt_env_s
    return np.column_stack([times, states])


def rollout_c(params: params_mod.Params, init: dict[str, list[float]], commands: np.ndarray,
              delay_s: float | None, float64: bool) -> np.ndarray:
    """The same trajectory from the C simulator (sim_c/, through its bindings)."""
    defaults = {"p": [0.0] * 3, "v": [0.0] * 3, "q": [1.0, 0.0, 0.0, 0.0], "w": [0.0] * 3,
                "motors": [params.hover_motor_speed_rad_s] * 4}
    state0 = np.concatenate([init.get(k, defaults[k]) for k in INIT_FIELDS])
    delay = None if delay_s is None else params.delay_steps(delay_s)
    if delay is not None and not 0 <= delay <= params.max_command_delay_steps:
        raise ValueError(f"command delay {delay_s * 1e3:.1f} ms outside [0, "
                         f"{params.delay.max_command_delay_s * 1e3:.1f}] ms (delay.max_command_delay_s)")
    states, _ = bindings.rollout(state0, commands[:, 1:], delay, float32=not float64)
    times = np.arange(len(states), dtype=np.float64) * params.dt_env_s
    return np.column_stack([times, states])


def format_csv(traj: np.ndarray, float64: bool) -> str:
    # 17 significant digits round-trip a float64, 9 a float32: the file holds the exact values.
    fmt = "%.17g" if float64 else "%.9g"
    buf = io.StringIO()
    buf.write(",".join(TRAJ_COLUMNS) + "\n")
    for row in traj:
        buf.write(",".join(fmt % x for x in row) + "\n")
    return buf.getvalue()


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="netcatch sim rollout",
        description="Run the 1 kHz flight model from an initial state through a 100 Hz command sequence.",
        epilog=typing.cast(str, __doc__).split("\n\n", 1)[1],
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--init", type=Path, required=True, help="INIT.json (initial state; omitted fields hover)")
    parser.add_argument("--commands", type=Path, required=True, help="CMDS.csv with columns t,c,wx,wy,wz")
    parser.add_argument("--out", type=Path, required=True, help="TRAJ.csv to write (atomically)")
    parser.add_argument("--delay-ms", type=float, default=None,
                        help="command delay in ms (default: delay.command_delay_s of the parameter file)")
    parser.add_argument("--float64", action="store_true", help="reference run in float64 (default float32)")
    parser.add_argument("--engine", choices=("jax", "c"), default="jax",
                        help="jax (training/quadrotor.py) or c (the C simulator in sim_c/); same model, same files")
    parser.add_argument("--params", type=Path, default=None, help="parameter file (default: params.toml)")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.float64 and args.engine == "jax":
        from netcatch.training import precision

        precision.enable_float64()

    try:
        check_output_file(args.out)
        p = params_mod.load(args.params)
        delay_s = delay_from_ms(p, args.delay_ms)
        init = load_init(args.init)
        check_init_range(p, init, args.init)
        commands = load_commands(args.commands, p.dt_env_s)
        engine = rollout if args.engine == "jax" else rollout_c
        traj = engine(p, init, commands, delay_s, args.float64)
    except (params_mod.ParamsError, RolloutInputError, OutputPathError, ValueError, RuntimeError) as err:
        print(f"netcatch sim rollout: error: {err}", file=sys.stderr)
        return 2
    bad = first_non_finite(traj)
    if bad is not None:
        print(f"netcatch sim rollout: error: the {args.engine} model's state became non-finite at t = "
              f"{traj[bad, 0]:.3f} s (step {bad}; finite up to t = {traj[max(bad - 1, 0), 0]:.3f} s): the flight left "
              f"the range the model holds; {args.out} not written", file=sys.stderr)
        return 1
    try:
        write_atomic(args.out, format_csv(traj, args.float64))
    except OSError as err:
        print(f"netcatch sim rollout: error: cannot write {args.out}: {err.strerror or err}", file=sys.stderr)
        return 2
    print(f"wrote {args.out}: {len(traj) - 1} steps of {p.dt_env_s * 1e3:.0f} ms "
          f"({'float64' if args.float64 else 'float32'}, {args.engine} engine)")
    return 0
