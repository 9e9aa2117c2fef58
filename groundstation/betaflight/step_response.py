"""Rate-step responses of the airframe through Betaflight beside our model's rate autopilot, on the same steps.

Betaflight's SITL (configured from params.toml [betaflight]) flies the airframe through the physics bridge; a
ground-station pilot holds it level at 2 m, then each step commands one body rate (roll, pitch or yaw) for
--step-s while the collective thrust holds the hover; the thrust step is +5 m/s^2 of collective. Our model flies the
same commands (sim_c, its rate autopilot and command delay) from hover. For each: the delay (to 10 % of the
step), the rise time (10 % to 90 %), the overshoot and the rate at the step's end (through Betaflight the median
of --repeats steps).

    python -m netcatch.groundstation.betaflight.step_response [--amplitude 3.0] [--json OUT]

It runs in a private network namespace of its own (the SITL's ports are fixed), so needs root and unshare.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shlex
import subprocess
import sys
import tempfile
import time
import typing
from pathlib import Path

import numpy as np

from netcatch import machine
from netcatch import params as params_mod
from netcatch.groundstation.betaflight import bridge, fc_config, msp, radio, sitl
from netcatch.sim_c import bindings

HOVER_Z_M = 2.0
AXES = ("roll", "pitch", "yaw")


def level_and_hold(state: np.ndarray, gravity: float) -> list[float]:
    """The pilot: collective thrust holding 2 m, body rates that level the vehicle, no yaw rate."""
    w, x, y, z = state[6:10]
    up_x, up_y = 2 * (x * z - w * y), 2 * (y * z + w * x)
    return [gravity + 6.0 * (HOVER_Z_M - state[2]) - 4.0 * state[5], -8.0 * up_y, 8.0 * up_x, 0.0]


def figures(t_s: np.ndarray, value: np.ndarray, start: float, target: float) -> dict[str, float | None]:
    """Delay (to 10 % of the change), rise time (10 % to 90 %), overshoot (%) and the value at the end."""
    change = target - start
    frac = (value - start) / change

    def first(level: float) -> float | None:
        hit = np.nonzero(frac >= level)[0]
        return float(t_s[hit[0]]) if len(hit) else None

    t10, t90 = first(0.1), first(0.9)
    return {"delay_s": t10, "rise_s": None if t10 is None or t90 is None else t90 - t10,
            "overshoot_percent": round(100.0 * max(0.0, float(frac.max()) - 1.0), 1),
            "end": round(float(value[-5:].mean()), 3)}


def betaflight_steps(p: params_mod.Params, workdir: Path, amplitude: float, step_s: float,
                     repeats: int, realtime_priority: int = 20) -> dict[str, typing.Any]:
    """Each step --repeats times through Betaflight: the median figures per step, each repeat's trace (time from the
    step, the stepped rate or the climb's acceleration) under "traces", and the bridge's figures."""
    g = p.sim.gravity_m_s2
    proc = fc_config.configure(workdir, p)["process"]
    results: dict[str, dict] = {"realtime": False}
    # In real time, as a session is: the SITL's threads, this process and so the bridge's and the transmitter's
    # threads at SCHED_FIFO when permitted (on a loaded or throttled machine the steps are otherwise Betaflight's
    # scheduling, not its rate loop)
    if realtime_priority > 0 and sitl.set_realtime(proc, realtime_priority):
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(realtime_priority))
            results["realtime"] = True
        except OSError:
            pass
    try:
        with bridge.Bridge([0.0, 0.0, HOVER_Z_M, 0.0], p.betaflight.bridge_reply_timeout_s,
                           p.betaflight.bridge_max_behind_s) as b:
            b.start()
            status = radio.connect(sitl.MSP_PORT, 10.0)
            port = radio.connect(fc_config.radio_port(p), 10.0)
            s = radio.Transmitter(port, radio.encoder(p, radio.identify_throttle(p, status, port)))
            radio.arm(status, lambda on: setattr(s, "switch", on))
            s.armed = True
            b.fly()
            trials: dict[str, list[dict]] = {}
            traces: dict[str, list[list[list[float]]]] = {}
            for name in [*AXES, "thrust"] * repeats:
                end = time.monotonic() + 1.5  # level and settled
                while time.monotonic() < end:
                    s.command = level_and_hold(b.read(), g)
                    time.sleep(0.002)
                start_state = b.read().copy()
                t0, rows = time.monotonic(), []
                held = level_and_hold(start_state, g)
                while (t := time.monotonic() - t0) < step_s:
                    command = [held[0], 0.0, 0.0, 0.0]
                    if name == "thrust":
                        command = [g + 5.0, *held[1:]]
                    else:
                        command[1 + AXES.index(name)] = amplitude
                    s.command = command
                    state = b.read()
                    rows.append([t, *state[10:13], *state[3:6]])
                    time.sleep(0.001)
                trace = np.array(rows)
                if name == "thrust":  # the climb's acceleration, from the vertical speed over 5 ms
                    acc = (trace[5:, 6] - trace[:-5, 6]) / (trace[5:, 0] - trace[:-5, 0])
                    t_s, value, start = trace[5:, 0], acc, 0.0
                else:
                    k = AXES.index(name)
                    t_s, value, start = trace[:, 0], trace[:, 1 + k], float(start_state[10 + k])
                trials.setdefault(name, []).append(figures(t_s, value, start, STEP_TARGET.get(name, amplitude)))
                traces.setdefault(name, []).append(np.column_stack([t_s, value]).round(5).tolist())
            for name, runs in trials.items():  # the median of the repeats, figure by figure
                results[name] = {key: (None if any(r[key] is None for r in runs) else
                                       float(np.median([r[key] for r in runs]))) for key in runs[0]}
                results[name]["repeats"] = len(runs)
            results["traces"] = traces
            s.alive = False
            b.read()
            results["bridge"] = b.stats.as_dict()
    finally:
        sitl.stop(proc)
    return results


STEP_TARGET = {"thrust": 5.0}  # the thrust step's acceleration, m/s^2; a rate step's target is --amplitude


def model_traces(p: params_mod.Params, amplitude: float, step_s: float, plant: dict | None = None,
                 steps: tuple[str, ...] = (*AXES, "thrust")) -> dict[str, np.ndarray]:
    """Our model's response to each of `steps` from hover (sim_c: the rate autopilot, motor lag and the command delay
    of `p`; `plant` overrides its airframe, e.g. {"rate_gain": [...]}): (time from the step, value) per step."""
    g = p.sim.gravity_m_s2
    init = np.zeros(17)
    init[2], init[6] = HOVER_Z_M, 1.0
    init[13:17] = p.hover_motor_speed_rad_s
    n = round(step_s / p.sim.dt_inner_s)
    t = np.arange(1, n + 1) * p.sim.dt_inner_s
    out: dict[str, np.ndarray] = {}
    for name in steps:
        command = np.tile([g, 0.0, 0.0, 0.0], (n, 1))
        if name == "thrust":
            command[:, 0] = g + STEP_TARGET["thrust"]
        else:
            command[:, 1 + AXES.index(name)] = amplitude
        states, _ = bindings.rollout(init, command, delay_steps=p.command_delay_steps, inner_steps=1, plant=plant)
        if name == "thrust":
            acc = (states[6:, 5] - states[1:-5, 5]) / (t[5:] - t[:-5])
            out[name] = np.column_stack([t[5:], acc])
        else:
            out[name] = np.column_stack([t, states[1:, 10 + AXES.index(name)]])
    return out


def model_steps(p: params_mod.Params, amplitude: float, step_s: float) -> dict[str, dict]:
    """The figures of `model_traces` (our model's rate loop as `p` has it)."""
    traces = model_traces(p, amplitude, step_s, {"rate_gain": list(p.autopilot.rate_gain_1_s)})
    return {name: figures(tr[:, 0], tr[:, 1], 0.0, STEP_TARGET.get(name, amplitude)) for name, tr in traces.items()}


def fit_rate_loop(p: params_mod.Params, betaflight_traces: dict[str, list], amplitude: float,
                  step_s: float) -> dict[str, typing.Any]:
    """Our rate loop's gains K_w (one per axis) and one command delay that make our model's rate-step responses
    nearest Betaflight's: least squares over every repeat's trace on the model's 1 ms grid, the delay on a whole-
    step grid up to delay.max_command_delay_s, each gain by golden-section search in [1, 400] 1/s."""
    dt = p.sim.dt_inner_s
    grid = np.arange(1, round(step_s / dt) + 1) * dt

    def on_grid(trace: list) -> np.ndarray:
        a = np.asarray(trace)
        return np.interp(grid, a[:, 0], a[:, 1], left=np.nan, right=np.nan)

    measured = {axis: np.array([on_grid(tr) for tr in betaflight_traces[axis]]) for axis in AXES}

    def error(axis: str, gain: float, delay: int) -> float:
        k = AXES.index(axis)
        gains = list(p.autopilot.rate_gain_1_s)
        gains[k] = gain
        trial = p.replace(delay__command_delay_s=delay * dt)
        model = model_traces(trial, amplitude, step_s, {"rate_gain": gains}, (axis,))[axis][:, 1]
        residual = measured[axis] - model[None, :]
        return float(np.sqrt(np.nanmean(residual * residual)))

    def best_gain(axis: str, delay: int) -> tuple[float, float]:
        lo, hi = math.log(1.0), math.log(400.0)
        ratio = (math.sqrt(5.0) - 1.0) / 2.0
        a, b = hi - ratio * (hi - lo), lo + ratio * (hi - lo)
        fa, fb = error(axis, math.exp(a), delay), error(axis, math.exp(b), delay)
        for _ in range(40):
            if fa < fb:
                hi, b, fb = b, a, fa
                a = hi - ratio * (hi - lo)
                fa = error(axis, math.exp(a), delay)
            else:
                lo, a, fa = a, b, fb
                b = lo + ratio * (hi - lo)
                fb = error(axis, math.exp(b), delay)
        gain = math.exp(0.5 * (lo + hi))
        return gain, error(axis, gain, delay)

    best: tuple[float, int, list[float], list[float]] | None = None
    for delay in range(p.max_command_delay_steps + 1):
        fits = [best_gain(axis, delay) for axis in AXES]
        total = sum(e * e for _, e in fits)
        if best is None or total < best[0]:
            best = (total, delay, [g for g, _ in fits], [e for _, e in fits])
    assert best is not None
    _, delay, gains, errors = best
    nominal = [error(axis, p.autopilot.rate_gain_1_s[k], p.command_delay_steps) for k, axis in enumerate(AXES)]
    return {"rate_gain_1_s": [round(g, 1) for g in gains], "command_delay_s": round(delay * dt, 6),
            "rms_error_rad_s": dict(zip(AXES, errors, strict=True)),
            "nominal_rms_error_rad_s": dict(zip(AXES, nominal, strict=True))}


def table(columns: dict[str, dict[str, dict]], amplitude: float) -> str:
    """One row per step, each figure as the columns' values side by side (their names in the header)."""
    names = " / ".join(columns)
    lines = [f"| step | delay (ms) {names} | rise 10-90 % (ms) | overshoot (%) | at the end |",
             "|---|---:|---:|---:|---:|"]

    def ms(v: float | None) -> str:
        return "-" if v is None else f"{1e3 * v:.0f}"

    for name in (*AXES, "thrust"):
        what = f"{name} rate {amplitude:g} rad/s" if name in AXES else "collective +5 m/s^2"
        cells = [" / ".join(fmt(c[name][key]) for c in columns.values())
                 for key, fmt in (("delay_s", ms), ("rise_s", ms), ("overshoot_percent", str), ("end", str))]
        lines.append(f"| {what} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m netcatch.groundstation.betaflight.step_response",
                                 description=__doc__.split("\n\n")[0])
    ap.add_argument("--amplitude", type=float, default=3.0, help="rate step, rad/s (default: %(default)s)")
    ap.add_argument("--step-s", type=float, default=0.4, help="how long each step is held (default: %(default)s)")
    ap.add_argument("--repeats", type=int, default=3, help="each step through Betaflight, median reported")
    ap.add_argument("--params", default=None)
    ap.add_argument("--realtime-priority", type=int, default=20,
                    help="SCHED_FIFO priority of the SITL and this process when permitted; 0: ordinary scheduling")
    ap.add_argument("--json", type=Path, default=None, help="also write the figures and traces here")
    ap.add_argument("--from-json", type=Path, default=None,
                    help="no SITL: the Betaflight steps of an earlier --json (its amplitude and step length)")
    ap.add_argument("--inside", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if not 0.0 < args.amplitude <= 6.0 or not 0.1 <= args.step_s <= 2.0 or args.repeats < 1:
        print("step_response: --amplitude must be in (0, 6] rad/s, --step-s in [0.1, 2] s and --repeats at least 1",
              file=sys.stderr)
        return 2
    if not args.inside and args.from_json is None:
        module = "netcatch.groundstation.betaflight.step_response"
        given = argv if argv is not None else sys.argv[1:]
        inner = " ".join(shlex.quote(a) for a in [sys.executable, "-m", module, *given, "--inside"])
        try:
            return subprocess.run(["unshare", "-n", "sh", "-c", f"ip link set lo up && {inner}"]).returncode
        except FileNotFoundError:
            print("step_response: needs unshare (util-linux) and root: the SITL's ports are fixed", file=sys.stderr)
            return 1
    try:
        p = params_mod.load(args.params)
        if args.from_json is not None:
            try:
                earlier = json.loads(args.from_json.read_text())
                bf, amplitude, step_s = earlier["betaflight"], float(earlier["amplitude"]), float(earlier["step_s"])
                if not all(name in bf["traces"] for name in AXES):
                    raise KeyError("traces")
            except (ValueError, KeyError, TypeError) as exc:
                print(f"step_response: {args.from_json}: not a step_response --json with traces ({exc})",
                      file=sys.stderr)
                return 2
        else:
            amplitude, step_s = args.amplitude, args.step_s
            with tempfile.TemporaryDirectory() as tmp:
                bf = betaflight_steps(p, Path(tmp), amplitude, step_s, args.repeats, args.realtime_priority)
        fit = fit_rate_loop(p, bf["traces"], amplitude, step_s)
        columns = {"our autopilot": model_steps(p, amplitude, step_s),
                   "airframe betaflight": model_steps(p.airframe("betaflight"), amplitude, step_s),
                   "Betaflight": bf}
    except (params_mod.ParamsError, fc_config.ConfigError, sitl.SitlError, radio.RadioError, msp.MspError,
            bridge.BridgeError, OSError) as exc:
        print(f"step_response: {exc}", file=sys.stderr)
        return 1
    print(table(columns, amplitude))
    print(f"bridge: {bf['bridge']['steps']} steps, {100 * bf['bridge']['late_share']:.2f} % late; real time: "
          f"{bf.get('realtime')}; machine: {machine.cpu_name()}, {os.cpu_count()} CPUs")
    rms = " ".join(f"{a} {fit['nominal_rms_error_rad_s'][a]:.3f} -> {fit['rms_error_rad_s'][a]:.3f}" for a in AXES)
    print(f"fitted to these steps (params.toml [airframe_betaflight]): rate_gain_1_s = {fit['rate_gain_1_s']}, "
          f"command_delay_s = {fit['command_delay_s']}; RMS rate error (rad/s) from our autopilot's: {rms}")
    if args.json and args.from_json is None:
        tmp_path = args.json.with_name(f".{args.json.name}.{os.getpid()}")
        tmp_path.write_text(json.dumps({"model": columns["our autopilot"], "betaflight": bf, "fit": fit,
                                        "amplitude": amplitude, "step_s": step_s}))
        tmp_path.replace(args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
