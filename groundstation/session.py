"""`netcatch gs run`: one headless lab session. It builds what is missing (LCM bindings, firmware, estimator,
renderer, the exports of the arena's shipped policies), draws the episodes' spawns (those of `netcatch eval` with
the same seed), then starts every process inside a private network namespace whose loopback carries the 224.0.0.0/4
multicast route (`--host-network` uses the machine's network instead), waits for the supervisor to finish the
episodes, stops everything (SIGTERM; the logger last, so it flushes), and analyses the log into the session
folder: session.lcmlog, summary.json, report.md, episode CSVs and the OSMesa trajectory PNGs. What is built:
session_build.py; the processes and their launcher: session_launch.py; faults: session_faults.py; the folder:
session_folder.py.

The session folder (--out) is written as a hidden sibling and renamed into place at the end; an existing --out
is replaced only when it is an earlier session folder (nothing in it but what a session writes), anything else
non-empty only with --force, and never the repository, a folder holding it, the home folder, / or the temporary
folder itself.

Ctrl-C is the kill switch (a person asking: the supervisor kills the flight computer, motors off at once, then
everything stops). SIGTERM and SIGHUP (a closed terminal) stop the session safely instead: a running episode is
aborted and landed, then everything stops and the summary is written. A process that dies is a fault, never a
kill: the supervisor aborts and lands the episode; the launcher restarts a dead mocap, estimator or evader so that
the next episode flies; any other death (flight computer, link, vehicle, logger) ends the session after the
landing. Every process dies with the launcher (a parent-death signal), none outlives the session.

Fault injection (`--inject FAULT@T`, repeatable; T seconds into the first episode, several each into an episode of
its own in the order given, or all into every episode with --inject-every-episode; `FAULT@LO-HI` draws T uniformly
in [LO, HI] s for each episode, from --seed):
mocap-dropout (the mocap source goes silent for --mocap-dropout-s), link-drop (fc_link sends nothing for
--link-drop-s), kill-evader, kill-estimator, kill-firmware, kill-fc-link (SIGKILL), kill-switch. Each injection's
time is recorded in processes/processes.json; the reactions are in the log.
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import shutil
import signal
import subprocess
import sys
import time
import typing
from pathlib import Path

from netcatch import params as params_mod
from netcatch.groundstation import analyse, messages
from netcatch.groundstation.session_build import SessionError, prepare, prepare_paths, write_spawns
from netcatch.groundstation.session_faults import FAULTS, parse_injections
from netcatch.groundstation.session_folder import DEFAULT_OUT, SESSION_MARKER, check_out, publish_folder, resolve_out
from netcatch.groundstation.session_launch import (
    detach_terminal,
    mocap_commands,
    parent_death_signal,
    process_commands,
    run_processes,
)
from netcatch.layout import write_atomic

NAMESPACE_SETUP = "ip link set lo up && ip route add 224.0.0.0/4 dev lo"
FIRMWARE_PORT = 29536



def in_namespace(argv: list[str]) -> int:
    """Re-run this module's inner command inside a private network namespace with the multicast route. SIGINT,
    SIGTERM and SIGHUP are passed on to the inner launcher, which decides (kill switch, or land and stop); the
    inner launcher gets SIGTERM if this process dies (unshare and sh exec it: it is our child)."""
    unshare = shutil.which("unshare")
    if unshare is None or shutil.which("ip") is None:
        raise SessionError("unshare (util-linux) and ip (iproute2) are needed for the private network namespace; "
                           "install them (scripts/bootstrap.sh) or pass --host-network")
    flags = "-n" if os.geteuid() == 0 else "-rn"
    inner = " ".join(shlex.quote(a) for a in [sys.executable, "-m", "netcatch.groundstation.session", *argv])
    child = subprocess.Popen([unshare, flags, "sh", "-c", f"{NAMESPACE_SETUP} && exec {inner}"],
                             preexec_fn=parent_death_signal)

    def forward(signum: int, _frame: typing.Any) -> None:
        if signum == signal.SIGHUP:
            detach_terminal()
        child.send_signal(signum)

    previous = {sig: signal.signal(sig, forward) for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)}
    try:
        while True:
            try:
                return child.wait()
            except InterruptedError:
                continue
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="netcatch gs run", description=__doc__.split("\n\n")[0],
                                 epilog=__doc__.split("\n\n", 1)[1], formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--episodes", type=int, default=3, help="episodes to fly (default: %(default)s)")
    ap.add_argument("--arena", default="small", choices=("small", "large"))
    ap.add_argument("--target", default="host", choices=("host", "qemu"), help="firmware build (default: host)")
    ap.add_argument("--fc", default="model", metavar="{model,betaflight-sitl}",
                    help="the airframe's board: our model's rate autopilot (default) or Betaflight's SITL, flown over "
                         "the radio path (groundstation/betaflight/README.md)")
    ap.add_argument("--variant", default="float", choices=("float", "int8"),
                    help="the shipped pursuer's export variant (default: float)")
    ap.add_argument("--pursuer", default=None, help="a pursuer export folder instead of the shipped policy")
    ap.add_argument("--evader", default="learned", help="learned (the shipped evader), hover, apf or an export folder")
    ap.add_argument("--out", default=DEFAULT_OUT, help="session folder (default: %(default)s in the repository); an "
                                                       "earlier session folder there is replaced")
    ap.add_argument("--force", action="store_true", help="replace a non-empty --out that is not a session folder")
    ap.add_argument("--seed", type=int, default=0, help="spawn and mocap-noise seed (default: 0)")
    ap.add_argument("--randomise-airframe", type=int, default=None, metavar="SEED",
                    help="fly a randomised airframe (model mismatch for the RMSE analysis)")
    ap.add_argument("--airframe", choices=params_mod.AIRFRAMES, default="nominal",
                    help="with --fc model: our rate loop as params.toml has it (nominal, the default) or fitted to "
                         "Betaflight's ([airframe_betaflight]: the simulation beside a Betaflight session)")
    ap.add_argument("--params", default=None, help="parameter file (default: params.toml)")
    ap.add_argument("--host-network", action="store_true", help="use the machine's network, not a namespace")
    ap.add_argument("--mocap", default="sim", help="mocap source: sim (default), natnet (a NatNet stand-in fed by "
                                                   "the vehicle, through the NatNet client), natnet:ADDR (a real "
                                                   "Motive server), replay:LOG")
    ap.add_argument("--lcm-url", default=None, help=f"LCM URL (default: {messages.SESSION_URL})")
    ap.add_argument("--firmware-port", type=int, default=FIRMWARE_PORT)
    ap.add_argument("--no-render", action="store_true", help="skip the PNGs")
    ap.add_argument("--progress-s", type=float, default=5.0, metavar="S",
                    help="seconds between progress lines (default: %(default)s)")
    ap.add_argument("--realtime-priority", type=int, default=20,
                    help="SCHED_FIFO priority of the processes when permitted; 0: ordinary scheduling (default 20)")
    ap.add_argument("--inject", action="append", default=[], metavar="FAULT@T",
                    help="inject a fault T s (or LO-HI: at random) into the first episode (several: one episode each, "
                         "in order): " + ", ".join(FAULTS))
    ap.add_argument("--inject-every-episode", action="store_true", help="inject into every episode")
    ap.add_argument("--mocap-dropout-s", type=float, default=0.2, help="injected mocap outage (default 0.2 s)")
    ap.add_argument("--link-drop-s", type=float, default=0.1, help="injected CAN link loss (default 0.1 s)")
    ap.add_argument("--inside", action="store_true", help=argparse.SUPPRESS)
    return ap


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    args = parser().parse_args(argv)
    if args.episodes < 1:
        print("netcatch gs run: --episodes must be at least 1", file=sys.stderr)
        return 2
    if not args.progress_s > 0:
        print("netcatch gs run: --progress-s must be a positive number of seconds", file=sys.stderr)
        return 2
    if args.fc.startswith("betaflight:"):
        print(f"netcatch gs run: --fc {args.fc}: a board on a serial device flies a real airframe, and a session "
              "still judges its episodes and measures them on the simulated airframe's state; configure and fly the "
              "board with `python -m netcatch.groundstation.betaflight.fc_config --board DEVICE` and the radio "
              "process's --board (groundstation/README.md, \"In a lab\")", file=sys.stderr)
        return 2
    if args.fc not in ("model", "betaflight-sitl"):
        print(f"netcatch gs run: --fc {args.fc!r}: expected model or betaflight-sitl", file=sys.stderr)
        return 2
    if args.airframe != "nominal" and args.fc != "model":
        print("netcatch gs run: --airframe is our model's rate loop (--fc model); through Betaflight its own flies",
              file=sys.stderr)
        return 2
    partial: Path | None = None
    try:
        params = params_mod.load(args.params)
        parse_injections(args.inject)
        mocap_commands(args, [], [], params.groundstation)  # a bad --mocap fails here, before anything starts
        if args.inside:
            out = Path(args.out)
            return run_processes(args, process_commands(args, prepare_paths(args), out), out)
        signal.signal(signal.SIGHUP, lambda *_: detach_terminal())  # a closed terminal does not end the session
        out = resolve_out(args.out)
        check_out(out, args.force)
        print("gs: building what the session needs", flush=True)
        paths = prepare(args)
        # The session is written into a hidden sibling and renamed into place once it is complete.
        out.parent.mkdir(parents=True, exist_ok=True)
        partial = out.parent / f".{out.name}.partial-{os.getpid()}"
        (partial / "processes").mkdir(parents=True)
        write_atomic(partial / SESSION_MARKER, json.dumps({"argv": argv, "utime": time.time_ns() // 1000}))
        write_spawns(params, args.arena, args.episodes, args.seed, partial / "spawns.json")
        t0 = time.monotonic()
        if args.host_network:
            code = run_processes(args, process_commands(args, paths, partial), partial)
        else:
            code = in_namespace([*argv, "--out", str(partial), "--inside"])
        print(f"gs: processes stopped after {time.monotonic() - t0:.1f} s; analysing", flush=True)
        summary = analyse.analyse_session(partial, params, args.arena, render=not args.no_render)
        publish_folder(partial, out)
        partial = None
        flown = sum("outcome" in e for e in summary["episodes"])
        if code == 0 and flown < args.episodes:  # the supervisor ended it early (no arm, no heartbeats)
            ended = [e for e in summary["events"] if e["kind"] in ("arm_failed", "startup_failed", "watchdog")]
            why = f"{ended[-1]['kind']}: {ended[-1]['detail']}" if ended else "the supervisor stopped"
            print(f"netcatch gs run: {flown} of {args.episodes} episodes were flown ({why})", file=sys.stderr)
            code = 1
    except (SessionError, params_mod.ParamsError, ValueError, OSError) as exc:
        print(f"netcatch gs run: {exc}", file=sys.stderr)
        return 1
    finally:
        if partial is not None and partial.exists():  # a session that did not finish: keep what it logged
            kept = partial.parent / f"{partial.name.split('.partial-')[0].lstrip('.')}.incomplete-{os.getpid()}"
            if (partial / "session.lcmlog").exists():
                partial.rename(kept)
                print(f"netcatch gs run: the incomplete session is in {kept}", file=sys.stderr)
            else:
                shutil.rmtree(partial)
    print(analyse.console_summary(summary))
    print(f"gs: session folder {out}")
    return code


if __name__ == "__main__":
    raise SystemExit(main())
