"""`netcatch gs run`: one headless lab session. It builds what is missing (LCM bindings, firmware, estimator,
renderer, the exports of the arena's shipped policies), draws the episodes' spawns (those of `netcatch eval` with
the same seed), then starts every process inside a private network namespace whose loopback carries the 224.0.0.0/4
multicast route (`--host-network` uses the machine's network instead), waits for the supervisor to finish the
episodes, stops everything (SIGTERM; the logger last, so it flushes), and analyses the log into the session
folder: session.lcmlog, summary.json, report.md, episode CSVs and the OSMesa trajectory PNGs.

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

import numpy as np

from netcatch import layout, machine
from netcatch import params as params_mod
from netcatch.groundstation import messages
from netcatch.layout import REPO, write_atomic

NAMESPACE_SETUP = "ip link set lo up && ip route add 224.0.0.0/4 dev lo"
FIRMWARE_PORT = 29536
DEFAULT_OUT = "runs/gs/latest"


class SessionError(RuntimeError):
    """A session that cannot start or did not finish; the message names the problem."""


def python_module(module: str) -> list[str]:
    return [sys.executable, "-m", f"netcatch.groundstation.{module}"]


def prepare(args: argparse.Namespace) -> dict[str, Path]:
    """Build what the session needs (make is a no-op when up to date): the arena's shipped exports, or check the
    export folders given instead, and the firmware with that pursuer built in."""
    paths = prepare_paths(args)
    from netcatch.sim_c import sil

    def check(role: str, directory: Path) -> None:
        try:
            sil.check_export(directory, role, args.arena)
        except sil.SilError as exc:
            raise SessionError(f"--{role}: {exc}") from exc

    shipped = [role for role, is_shipped in (("pursuer", args.pursuer is None), ("evader", args.evader == "learned"))
               if is_shipped]
    if args.pursuer is not None:  # the folders given, before the build, so a wrong one fails at once
        check("pursuer", paths["pursuer"])
    if args.evader not in ("learned", "hover", "apf"):
        check("evader", paths["evader"])
    # The small arena's shipped pursuer is built by `make firmware` (both variants, every target); others below.
    firmware_built = args.pursuer is None and args.arena == "small"
    targets = ["lcm", "groundstation", "sim_c", "firmware" if firmware_built else "can"]
    targets += [str((paths[role] / "nc_model.h").relative_to(REPO)) for role in shipped]
    out = subprocess.run(["make", "-s", *targets], cwd=REPO, capture_output=True, text=True, timeout=1800)
    if out.returncode != 0:
        raise SessionError(f"make {' '.join(targets)} failed:\n{out.stdout[-4000:]}{out.stderr[-4000:]}")
    for role in shipped:  # the arena's own policies, never the other arena's
        check(role, paths[role])
    if not firmware_built:
        out = subprocess.run(["make", "-s", "-C", "firmware", f"MODEL_DIR={paths['pursuer'].resolve()}",
                              f"OUT={paths['firmware'].parents[1].resolve()}", "PARAMS_INCLUDE=../build/include",
                              "host", *(["m4f"] if args.target == "qemu" else [])],
                             cwd=REPO, capture_output=True, text=True, timeout=900)
        if out.returncode != 0:
            raise SessionError(f"building the firmware for {paths['pursuer']} failed:\n{out.stdout}{out.stderr}")
    for name in ("firmware_m4f" if args.target == "qemu" else "firmware", "estimator", "stallmon"):
        if not paths[name].exists():
            raise SessionError(f"{name} binary {paths[name]} missing after the build")
    if args.fc == "betaflight-sitl":
        from netcatch.groundstation.betaflight import bridge, sitl

        try:
            sitl.executable()
        except sitl.SitlError as exc:
            raise SessionError(str(exc)) from exc
        if not bridge.LIBRARY.exists():
            raise SessionError(f"{bridge.LIBRARY} missing after the build")
    if args.target == "qemu" and shutil.which("qemu-system-arm") is None:
        raise SessionError("--target qemu needs qemu-system-arm (scripts/bootstrap.sh installs it)")
    return paths


def write_spawns(p: params_mod.Params, arena: str, episodes: int, seed: int, path: Path) -> None:
    from netcatch.sim_c import sil

    spawns = sil.spawns(p, arena, episodes, seed)
    write_atomic(path, json.dumps(spawns.tolist()))


def process_commands(args: argparse.Namespace, paths: dict[str, Path], out: Path) -> list[tuple[str, list[str]]]:
    """(name, argv) of every process, in start order (the logger first, the supervisor last)."""
    p = params_mod.load(args.params)
    g = p.groundstation
    url = args.lcm_url or messages.SESSION_URL
    common = ["--lcm-url", url] + (["--params", args.params] if args.params else [])
    logger = lcm_logger()
    vehicle = python_module("vehicle") + common
    if args.randomise_airframe is not None:
        vehicle += ["--randomise-airframe", str(args.randomise_airframe)]
    if args.airframe != "nominal":
        vehicle += ["--airframe", args.airframe]
    mocap = python_module("mocap") + common + ["--seed", str(args.seed), "--dropout-s", str(args.mocap_dropout_s)]
    supervisor = python_module("supervisor") + common + ["--episodes", str(args.episodes), "--arena", args.arena,
                                                         "--spawns", str(out / "spawns.json")]
    # Through Betaflight (--fc betaflight-sitl): its SITL, configured and read back, as the board; the vehicle's
    # physics in lockstep with it; the radio path from the flight computer's commands into it.
    betaflight: list[tuple[str, list[str]]] = []
    radio: list[tuple[str, list[str]]] = []
    if args.fc == "betaflight-sitl":
        betaflight = [("betaflight", python_module("betaflight.fc_process") + common
                       + ["--workdir", str(out / "betaflight")])]
        vehicle += ["--fc", "betaflight-sitl", "--wait-for", str(out / "betaflight" / "config.json")]
        radio = [("radio", python_module("betaflight.radio") + common
                  + ["--throttle-map", str(out / "betaflight" / "throttle_map.json"),
                     "--wait-for", str(out / "betaflight" / "config.json")])]
        supervisor += ["--betaflight"]
    return [
        ("logger", [str(logger), f"--lcm-url={url}", "-f", "--flush-interval=50", str(out / "session.lcmlog")]),
        # The machine's witness: CPU stalls (NC_HOST_STALL) that analyse.py puts aborted episodes down to.
        ("stallmon", [str(paths["stallmon"]), "--lcm-url", url, "--report-us",
                      str(round(g.host_stall_report_s * 1e6))]),
        ("firmware", firmware_command(args, paths, out)),
        ("estimator", [str(paths["estimator"]), "--lcm-url", url, "--rate-hz", str(g.mocap_rate_hz),
                       "--coast-timeout-s", str(g.estimator_coast_timeout_s),
                       "--position-noise-m", str(max(g.mocap_position_noise_m, 1e-5))]),
        *betaflight,
        ("vehicle", vehicle),
        *mocap_commands(args, mocap, common, g),
        ("evader", python_module("evader") + common + ["--evader", str(paths["evader"]) if args.evader not in
                                                       ("hover", "apf") else args.evader, "--arena", args.arena]),
        ("fc_link", python_module("fc_link") + common + ["--can-interface", "serial", "--can-channel",
                                                         f"socket://127.0.0.1:{args.firmware_port}",
                                                         "--link-drop-s", str(args.link_drop_s)]),
        *radio,
        ("supervisor", supervisor),
    ]


def lcm_logger() -> Path:
    """The lcm wheel's lcm-logger binary itself, not the .venv/bin wrapper script that runs it as its child: the
    launcher's signals and the parent-death signal must reach the process that writes the log."""
    import lcm

    binary = Path(lcm.__file__).resolve().parents[1] / "bin" / "lcm-logger"
    return binary if binary.exists() else REPO / ".venv" / "bin" / "lcm-logger"


def realtime_prefix(priority: int) -> list[str]:
    """`chrt -f PRIORITY` when this user may use SCHED_FIFO (root, not inside a user namespace), else nothing:
    the session still runs, with the scheduler's ordinary wake-up latency in its jitter figures."""
    chrt = shutil.which("chrt")
    if priority <= 0 or chrt is None:
        return []
    ok = subprocess.run([chrt, "-f", str(priority), "true"], capture_output=True).returncode == 0
    return [chrt, "-f", str(priority)] if ok else []


def rss_kb(pid: int) -> int | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except (OSError, ValueError, IndexError):
        pass
    return None


def mocap_commands(args: argparse.Namespace, simulated: list[str], common: list[str],
                   g: params_mod.GroundstationParams) -> list[tuple[str, list[str]]]:
    """The mocap source (`--mocap`): sim (from the vehicle's truth), natnet (a NatNet stand-in fed by the vehicle,
    streaming to the NatNet client: the lab's data path, dry), natnet:ADDR (a real Motive server; needs
    --host-network) or replay:LOG (the NC_MOCAP frames of a log at their recorded pace)."""
    kind, _, arg = args.mocap.partition(":")
    dropout = ["--dropout-s", str(args.mocap_dropout_s)]
    if kind == "sim" and not arg:
        return [("mocap", simulated)]
    if kind == "natnet" and not arg:
        return [("natnet_sim", python_module("natnet_sim") + common +
                 ["--from-truth", "--position-noise-m", str(g.mocap_position_noise_m), "--seed", str(args.seed)]),
                ("mocap", python_module("natnet") + common + dropout)]
    if kind == "natnet":
        return [("mocap", python_module("natnet") + common + ["--server-address", arg] + dropout)]
    if kind == "replay" and arg:
        if not Path(arg).is_file():
            raise ValueError(f"--mocap replay:{arg}: no such log")
        return [("mocap", python_module("mocap_replay") + common + [str(Path(arg).resolve())] + dropout)]
    raise ValueError(f"--mocap {args.mocap!r}: expected sim, natnet, natnet:ADDR or replay:LOG")


def qemu_link_command(elf: Path, port: int) -> list[str]:
    """QEMU running the M4F link `elf` on ast1030-evb (firmware/ports/m4f/board_ast1030.c: a UART with a receive
    FIFO), the UART carried to a TCP server on `port` (nodelay: QEMU writes the UART's bytes one at a time), the
    boot self-test on stdout through semihosting."""
    return ["qemu-system-arm", "-M", "ast1030-evb", "-display", "none", "-monitor", "none",
            "-semihosting-config", "enable=on,target=native",
            "-serial", f"tcp:127.0.0.1:{port},server=on,wait=off,nodelay=on", "-kernel", str(elf)]


def firmware_command(args: argparse.Namespace, paths: dict[str, Path], out: Path) -> list[str]:
    """The flight computer: the host build as a process, or the Cortex-M4F build under QEMU."""
    if args.target == "qemu":
        return qemu_link_command(paths["firmware_m4f"], args.firmware_port)
    return [str(paths["firmware"]), "--port", str(args.firmware_port),
            "--stats-file", str(out / "processes" / "firmware_stats.json")]


FAULTS = {"mocap-dropout": ("mocap", signal.SIGUSR2), "link-drop": ("fc_link", signal.SIGUSR2),
          "kill-evader": ("evader", signal.SIGKILL), "kill-estimator": ("estimator", signal.SIGKILL),
          "kill-firmware": ("firmware", signal.SIGKILL), "kill-fc-link": ("fc_link", signal.SIGKILL),
          "kill-switch": ("supervisor", signal.SIGUSR1)}
# Restarted by the launcher when they die (they hold no link state); any other death ends the session after the
# supervisor has landed the episode.
RESTARTABLE = ("mocap", "estimator", "evader", "natnet_sim", "stallmon")
MAX_RESTARTS = 100
# What a session writes into its folder: a folder holding nothing else is an earlier session's (replaceable).
SESSION_MARKER = ".netcatch-session"
SESSION_ENTRIES = (SESSION_MARKER, "session.lcmlog", "summary.json", "report.md", "spawns.json", "processes",
                   "render", "betaflight")


def parse_injections(specs: list[str]) -> list[tuple[str, float, float]]:
    """(fault, lo, hi) per --inject: FAULT@T (lo = hi = T) or FAULT@LO-HI (T drawn in [LO, HI] per episode)."""
    out = []
    for spec in specs:
        fault, _, at = spec.partition("@")
        lo_text, dash, hi_text = at.partition("-")
        try:
            lo = float(lo_text)
            hi = float(hi_text) if dash else lo
        except ValueError:
            lo = hi = -1.0
        if fault not in FAULTS or not (0.0 <= lo <= hi < float("inf")):
            raise ValueError(f"--inject {spec!r}: expected FAULT@SECONDS or FAULT@LO-HI (seconds, 0 <= LO <= HI) "
                             f"with FAULT one of {', '.join(FAULTS)}")
        out.append((fault, lo, hi))
    return out


def resolve_out(text: str) -> Path:
    """--out as an absolute path: relative to the current directory (the default, runs/gs/latest, to the
    repository). Refuses an empty path."""
    if not text.strip():
        raise SessionError("--out is empty: name the session folder")
    path = Path(text).expanduser()
    base = REPO if text == DEFAULT_OUT else Path.cwd()
    return (path if path.is_absolute() else base / path).resolve()


def is_session_folder(path: Path) -> bool:
    entries = {e.name for e in path.iterdir()}
    return bool(entries) and entries <= set(SESSION_ENTRIES) | {
        e for e in entries if e.startswith("episode_") and e.endswith(".csv")} and (
        SESSION_MARKER in entries or "spawns.json" in entries)


def check_out(out: Path, force: bool) -> None:
    """Refuse an --out whose replacement would delete what the user did not ask to delete."""
    import tempfile

    protected = {Path("/"), Path.home().resolve(), REPO, Path(tempfile.gettempdir()).resolve(), *REPO.parents}
    if out in protected:
        raise SessionError(f"--out {out}: refusing to use the repository, a folder holding it, the home folder, / or "
                           "the temporary folder as a session folder (it would be replaced whole)")
    if out.exists() and not out.is_dir():
        raise SessionError(f"--out {out} is a file, not a folder; nothing was changed")
    if out.exists() and any(out.iterdir()) and not is_session_folder(out) and not force:
        raise SessionError(f"--out {out} is not empty and not an earlier session folder; nothing was changed (pass "
                           "--force to replace it whole, or name another folder)")


def publish_folder(partial: Path, out: Path) -> None:
    """Rename the finished session folder into place; a folder already at --out (checked by check_out) is moved
    aside first and deleted only once the new one is in place."""
    old = out.parent / f".{out.name}.old-{os.getpid()}"
    if out.exists():
        out.rename(old)
    partial.rename(out)
    if old.exists():
        shutil.rmtree(old)


def parent_death_signal() -> None:
    """preexec_fn: the child gets SIGTERM when the launcher dies (PR_SET_PDEATHSIG, kept across exec), so no
    process outlives a session whose launcher was killed."""
    import ctypes

    ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG = 1


class SessionWatch:
    """The launcher's view of the session (NC_SUPERVISOR_STATE, NC_SUPERVISOR_EVENT): to time fault injections
    and to say in the progress line how far the session is and how its episodes ended."""

    def __init__(self, url: str) -> None:
        import lcm

        from netcatch.groundstation.analyse import OUTCOMES

        self.lc = lcm.LCM(url)
        self.state: typing.Any = None
        self.outcomes: dict[str, int] = dict.fromkeys(OUTCOMES, 0)
        self.receiver = messages.Receiver()
        self.lc.subscribe("NC_SUPERVISOR_STATE", self._on_state)
        self.lc.subscribe("NC_SUPERVISOR_EVENT", self._on_event)

    def _on_state(self, channel: str, data: bytes) -> None:
        msg = self.receiver.decode(channel, data)
        if msg is not None:
            self.state = msg

    def _on_event(self, channel: str, data: bytes) -> None:
        msg = self.receiver.decode(channel, data)
        if msg is not None and msg.kind in self.outcomes:
            self.outcomes[msg.kind] += 1

    def progress(self) -> str:
        """E.g. ", episode 12/50 (3.4 s), 8 catch, 2 pursuer_crash, 1 timeout"; empty before the first state."""
        if self.state is None or self.state.episode < 0:
            return ", starting" if self.state is not None else ""
        ended = ", ".join(f"{n} {kind}" for kind, n in self.outcomes.items() if n)
        return (f", episode {self.state.episode + 1}/{self.state.episodes_total} ({self.state.episode_time_s:.1f} s)"
                + (f", {ended}" if ended else ""))

    def wait(self, timeout_s: float) -> None:
        import select

        ready, _, _ = select.select([self.lc.fileno()], [], [], timeout_s)
        if ready:
            self.lc.handle_timeout(0)


def run_processes(args: argparse.Namespace, commands: list[tuple[str, list[str]]], out: Path) -> int:
    """Inside the namespace: start, supervise, stop. Writes processes/processes.json. Returns 0 when the
    supervisor finished the session."""
    logs = out / "processes"
    logs.mkdir(parents=True, exist_ok=True)
    procs: dict[str, subprocess.Popen[bytes]] = {}
    started: dict[str, float] = {}
    signals: list[int] = []

    def on_signal(signum: int, _frame: typing.Any) -> None:
        if signum == signal.SIGHUP:
            detach_terminal()
        signals.append(signum)

    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, on_signal)
    env = {**os.environ, "PYTHONUNBUFFERED": "1", "JAX_PLATFORMS": "cpu"}
    p = params_mod.load(args.params)
    fc = p.flight_controller
    land_s = (p.groundstation.hold_s + p.arena(args.arena).height_m / (fc.descent_speed_m_s
              - abs(fc.climb_rate_estimate_error_m_s)) + p.firmware.failsafe_touchdown_margin_s + 2.0)
    deadline = time.monotonic() + 90.0 + args.episodes * (p.task.episode_s + p.groundstation.settle_s + 3.0)
    deadline += args.episodes * land_s if args.inject else land_s  # every episode may end in a landing
    failure = ""
    prefix = realtime_prefix(args.realtime_priority)
    print(f"gs: {'SCHED_FIFO priority ' + str(args.realtime_priority) if prefix else 'no real-time priority'}",
          flush=True)
    if prefix:  # the Python processes raise themselves once imported (process.Process.run): imports at
        env["NETCATCH_RT_PRIORITY"] = str(args.realtime_priority)  # FIFO priority would starve each other
    # Not QEMU: its emulated core polls the UART and its threads spin at 100 % of both cores; at real-time
    # priority they held the cores against the session's own processes (QEMU sessions failed safe on stale
    # input with no fault injected). At ordinary priority every real-time process preempts them.
    argvs = {name: argv if argv[0] in (sys.executable, "qemu-system-arm") else prefix + argv
             for name, argv in commands}

    def start(name: str) -> None:
        with open(logs / f"{name}.log", "ab") as log:
            # Own session: a terminal's Ctrl-C reaches only the launcher, which turns it into the kill switch
            # and an orderly stop instead of every process dying at once; the parent-death signal ends the
            # process if the launcher itself is killed.
            procs[name] = subprocess.Popen(argvs[name], stdout=log, stderr=subprocess.STDOUT, cwd=REPO, env=env,
                                           start_new_session=True, preexec_fn=parent_death_signal)
        started.setdefault(name, time.monotonic())
        print(f"gs: started {name} (pid {procs[name].pid})", flush=True)

    steal_before = machine.cpu_jiffies()
    for name, _ in commands:
        start(name)
        time.sleep(0.05)
    supervisor = procs["supervisor"]
    cpu: dict[str, float | None] = {}
    last_report = 0.0
    watch = SessionWatch(args.lcm_url or messages.SESSION_URL)
    pending = parse_injections(args.inject)
    rng = np.random.default_rng(args.seed)
    injected: list[dict[str, typing.Any]] = []
    deaths: list[dict[str, typing.Any]] = []
    restarts: dict[str, int] = {}
    from netcatch.groundstation import process as process_mod
    from netcatch.groundstation.supervisor_states import RUNNING

    draws: dict[tuple[int, int], float] = {}  # (injection, episode) -> its time in that episode
    done_injections: set[tuple[int, int]] = set()
    memory: dict[str, list[tuple[float, int]]] = {}
    last_memory = 0.0
    stop_sent_s = 0.0
    while supervisor.poll() is None:
        st = watch.state
        for k, (fault, lo, hi) in enumerate(pending):
            if st is None or st.state != RUNNING:
                continue
            at = draws.setdefault((k, st.episode), float(rng.uniform(lo, hi)))
            if st.episode_time_s < at or (k, st.episode) in done_injections:
                continue
            if not args.inject_every_episode and (  # once each, in their own episodes, in the order given
                    any(i == k for i, _ in done_injections)
                    or (k > 0 and not any(i == k - 1 and e < st.episode for i, e in done_injections))):
                continue
            done_injections.add((k, st.episode))
            name, sig = FAULTS[fault]
            if procs[name].poll() is None:
                # stamped before the signal: the launcher runs below the session's real-time processes, and the
                # one it signals may act (and the firmware fail safe) before the launcher runs again
                utime = process_mod.utime_now()
                procs[name].send_signal(sig)
                injected.append({"fault": fault, "episode": st.episode, "episode_time_s": st.episode_time_s,
                                 "utime": utime})
                print(f"gs: injected {fault} at {st.episode_time_s:.2f} s of episode {st.episode}", flush=True)
        while signals:
            signum = signals.pop(0)
            if signum == signal.SIGINT:  # a person at the terminal: the kill switch
                failure = failure or "interrupted: kill switch"
                supervisor.send_signal(signal.SIGUSR1)
            elif not stop_sent_s:  # SIGTERM, SIGHUP: land and stop
                failure = failure or f"stopped by {signal.Signals(signum).name}: the episode was landed"
                supervisor.send_signal(signal.SIGUSR2)
                stop_sent_s = time.monotonic()
        for name, pr in list(procs.items()):
            if name == "supervisor" or pr.poll() is None or name in {d["name"] for d in deaths if not d["restarted"]}:
                continue
            restart = name in RESTARTABLE and restarts.get(name, 0) < MAX_RESTARTS
            deaths.append({"name": name, "exit_code": pr.returncode, "utime": process_mod.utime_now(),
                           "episode": st.episode if st is not None else -1, "restarted": restart})
            print(f"gs: {name} exited with {pr.returncode} (see processes/{name}.log); "
                  + ("restarting it" if restart else "the supervisor lands the episode and ends the session"),
                  flush=True)
            if restart:
                restarts[name] = restarts.get(name, 0) + 1
                start(name)
            elif not stop_sent_s:  # it will not come back: land this episode, then end the session
                supervisor.send_signal(signal.SIGUSR2)
                stop_sent_s = time.monotonic()
        if time.monotonic() > deadline and not stop_sent_s:
            failure = failure or "the session overran its time limit: the episode was landed"
            supervisor.send_signal(signal.SIGUSR2)
            stop_sent_s = time.monotonic()
        if stop_sent_s and time.monotonic() - stop_sent_s > land_s + 5.0:
            failure += "; the supervisor did not finish after the stop request"
            break
        for n, pr in procs.items():
            cpu[n] = machine.process_cpu_seconds(pr.pid) or cpu.get(n)
        if time.monotonic() - last_memory > 1.0:  # memory over the session (a soak must not grow)
            last_memory = time.monotonic()
            for n, pr in procs.items():
                kb = rss_kb(pr.pid)
                if kb is not None:
                    memory.setdefault(n, []).append((round(last_memory - started[n], 1), kb))
        if time.monotonic() - last_report > args.progress_s:
            last_report = time.monotonic()
            print(f"gs: {time.monotonic() - started['logger']:.0f} s{watch.progress()}", flush=True)
        watch.wait(0.05)
    for signum in signals:  # came as the supervisor finished: still the user's word on how the session ended
        failure = failure or f"stopped by {signal.Signals(signum).name} as the session ended"
    ended: dict[str, float] = {}
    # Stop in reverse start order; the logger last, after the others' final messages. Signals go to each
    # process group, so that nothing a process started outlives it.
    for name in reversed([n for n, _ in commands]):
        pr = procs[name]
        cpu[name] = machine.process_cpu_seconds(pr.pid) or cpu.get(name)
        if pr.poll() is None:
            if name == "logger":  # after the others' last messages; SIGINT: lcm-logger flushes and exits 0
                time.sleep(0.3)
            signal_group(pr, signal.SIGINT if name == "logger" else signal.SIGTERM)
        try:
            pr.wait(timeout=10)
        except subprocess.TimeoutExpired:
            signal_group(pr, signal.SIGKILL)
            pr.wait()
            failure = failure or f"{name} ignored SIGTERM and was killed"
        ended[name] = time.monotonic()
    states = {}
    for name, pr in procs.items():
        text = (logs / f"{name}.log").read_text(errors="replace")
        last_json = None
        for line in reversed(text.splitlines()):
            if line.startswith("{"):
                try:
                    last_json = json.loads(line)
                    break
                except ValueError:
                    continue
        stats_file = logs / f"{name}_stats.json"  # the firmware writes its statistics to a file
        if stats_file.exists():
            last_json = json.loads(stats_file.read_text())
        wall = ended[name] - started[name]
        states[name] = {"pid": pr.pid, "exit_code": pr.returncode, "wall_s": round(wall, 3),
                        "cpu_s": cpu.get(name), "cpu_percent": None if cpu.get(name) is None else
                        round(100.0 * typing.cast(float, cpu[name]) / max(wall, 1e-9), 2), "final_stats": last_json,
                        "rss_kb": memory_summary(memory.get(name, [])), "restarts": restarts.get(name, 0)}
    lost = [d for d in deaths if not d["restarted"]]
    if lost and not failure:
        failure = "process " + ", ".join(f"{d['name']} died (exit {d['exit_code']})" for d in lost)
    steal = machine.steal_percent(steal_before, machine.cpu_jiffies())
    write_atomic(logs / "processes.json", json.dumps({"failure": failure, "injected": injected, "deaths": deaths,
                                                     "processes": states, "steal_percent": steal}, indent=1))
    if failure:
        print(f"gs: {failure}", file=sys.stderr)
    return 1 if failure or supervisor.returncode != 0 else 0


def signal_group(pr: subprocess.Popen[bytes], sig: int) -> None:
    try:
        os.killpg(pr.pid, sig)
    except (ProcessLookupError, PermissionError):
        pass


def memory_summary(samples: list[tuple[float, int]]) -> dict[str, typing.Any] | None:
    """RSS at 10 s (after start-up), at the end and its peak; growth per minute from a straight-line fit."""
    if len(samples) < 2:
        return None
    settled = [(t, kb) for t, kb in samples if t >= 10.0] or samples
    t, kb = (np.asarray(v, np.float64) for v in zip(*settled, strict=True))
    slope = float(np.polyfit(t, kb, 1)[0]) * 60.0 if len(settled) > 2 and np.ptp(t) > 0 else 0.0
    return {"first": int(kb[0]), "last": int(kb[-1]), "max": int(max(k for _, k in samples)),
            "growth_kb_per_min": round(slope, 1), "samples": len(samples)}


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


def detach_terminal() -> None:
    """After SIGHUP the terminal is gone: writing to it would fail, so output goes to /dev/null from here on."""
    devnull = os.open(os.devnull, os.O_WRONLY)
    for fd in (1, 2):
        os.dup2(devnull, fd)
    os.close(devnull)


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
        from netcatch.groundstation import analyse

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


def prepare_paths(args: argparse.Namespace) -> dict[str, Path]:
    """The paths `prepare` built (inside the namespace nothing is rebuilt)."""
    pursuer = (Path(args.pursuer) if args.pursuer else
               layout.export_dir(layout.shipped_export_folder(args.arena, args.variant)))
    evader = (str(layout.export_dir(layout.shipped_export_folder(args.arena, "evader_float")))
              if args.evader == "learned" else args.evader)
    return {"pursuer": pursuer, "firmware": layout.firmware_dir(pursuer.name, "host") / "nc_fc_link",
            "firmware_m4f": layout.firmware_dir(pursuer.name, "m4f") / "nc_fc_link.elf",
            "estimator": layout.BUILD / "groundstation" / "nc_estimator",
            "stallmon": layout.BUILD / "groundstation" / "nc_stallmon",
            "evader": Path(evader)}


if __name__ == "__main__":
    raise SystemExit(main())
