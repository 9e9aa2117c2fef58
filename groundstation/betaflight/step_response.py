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
import os
import shlex
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from netcatch import params as params_mod
from netcatch.groundstation.betaflight import bridge, fc_config, radio, sitl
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
                     repeats: int) -> dict[str, dict]:
    g = p.sim.gravity_m_s2
    proc = fc_config.configure(workdir, p)["process"]
    results: dict[str, dict] = {}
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
                    trials.setdefault(name, []).append(figures(trace[5:, 0], acc, 0.0, 5.0))
                else:
                    k = AXES.index(name)
                    trials.setdefault(name, []).append(
                        figures(trace[:, 0], trace[:, 1 + k], float(start_state[10 + k]), amplitude))
            for name, runs in trials.items():  # the median of the repeats, figure by figure
                results[name] = {key: (None if any(r[key] is None for r in runs) else
                                       float(np.median([r[key] for r in runs]))) for key in runs[0]}
                results[name]["repeats"] = len(runs)
            s.alive = False
            b.read()
            results["bridge"] = b.stats.as_dict()
    finally:
        sitl.stop(proc)
    return results


def model_steps(p: params_mod.Params, amplitude: float, step_s: float) -> dict[str, dict]:
    g = p.sim.gravity_m_s2
    init = np.zeros(17)
    init[2], init[6] = HOVER_Z_M, 1.0
    init[13:17] = np.sqrt(p.vehicle.mass_kg * g / 4 / p.vehicle.thrust_coeff_n_per_rad_s2)
    n = round(step_s / p.sim.dt_inner_s)
    t = np.arange(1, n + 1) * p.sim.dt_inner_s
    out: dict[str, dict] = {}
    for name in (*AXES, "thrust"):
        command = np.tile([g, 0.0, 0.0, 0.0], (n, 1))
        if name == "thrust":
            command[:, 0] = g + 5.0
        else:
            command[:, 1 + AXES.index(name)] = amplitude
        states, _ = bindings.rollout(init, command, inner_steps=1)
        if name == "thrust":
            acc = (states[6:, 5] - states[1:-5, 5]) / (t[5:] - t[:-5])
            out[name] = figures(t[5:], acc, 0.0, 5.0)
        else:
            out[name] = figures(t, states[1:, 10 + AXES.index(name)], 0.0, amplitude)
    return out


def table(model: dict[str, dict], betaflight: dict[str, dict], amplitude: float) -> str:
    lines = ["| step | delay (ms) model / Betaflight | rise 10-90 % (ms) | overshoot (%) | at the end |",
             "|---|---:|---:|---:|---:|"]

    def ms(v: float | None) -> str:
        return "-" if v is None else f"{1e3 * v:.0f}"

    for name in (*AXES, "thrust"):
        m, b = model[name], betaflight[name]
        what = f"{name} rate {amplitude:g} rad/s" if name in AXES else "collective +5 m/s^2"
        lines.append(f"| {what} | {ms(m['delay_s'])} / {ms(b['delay_s'])} | {ms(m['rise_s'])} / {ms(b['rise_s'])} | "
                     f"{m['overshoot_percent']} / {b['overshoot_percent']} | {m['end']} / {b['end']} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m netcatch.groundstation.betaflight.step_response",
                                 description=__doc__.split("\n\n")[0])
    ap.add_argument("--amplitude", type=float, default=3.0, help="rate step, rad/s (default: %(default)s)")
    ap.add_argument("--step-s", type=float, default=0.4, help="how long each step is held (default: %(default)s)")
    ap.add_argument("--repeats", type=int, default=3, help="each step through Betaflight, median reported")
    ap.add_argument("--params", default=None)
    ap.add_argument("--json", type=Path, default=None, help="also write the figures here")
    ap.add_argument("--inside", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if not 0.0 < args.amplitude <= 6.0 or not 0.1 <= args.step_s <= 2.0:
        print("step_response: --amplitude must be in (0, 6] rad/s and --step-s in [0.1, 2] s", file=sys.stderr)
        return 2
    if not args.inside:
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
        with tempfile.TemporaryDirectory() as tmp:
            bf = betaflight_steps(p, Path(tmp), args.amplitude, args.step_s, args.repeats)
        model = model_steps(p, args.amplitude, args.step_s)
    except (params_mod.ParamsError, fc_config.ConfigError, sitl.SitlError, radio.RadioError, OSError) as exc:
        print(f"step_response: {exc}", file=sys.stderr)
        return 1
    print(table(model, bf, args.amplitude))
    print(f"bridge: {bf['bridge']['steps']} steps, {100 * bf['bridge']['late_share']:.2f} % late; machine: "
          f"{os.cpu_count()} CPUs")
    if args.json:
        tmp_path = args.json.with_name(f".{args.json.name}.{os.getpid()}")
        tmp_path.write_text(json.dumps({"model": model, "betaflight": bf, "amplitude": args.amplitude}, indent=1))
        tmp_path.replace(args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
