"""The session's processes: their command lines, and the launcher that starts them, supervises them (fault
injections, deaths and restarts, memory and CPU), stops them in order and writes processes/processes.json."""

from __future__ import annotations

import argparse
import ctypes
import json
import os
import select
import shutil
import signal
import subprocess
import sys
import time
import typing
from pathlib import Path

import lcm
import numpy as np

from netcatch import machine
from netcatch import params as params_mod
from netcatch.groundstation import messages
from netcatch.groundstation import process as process_mod
from netcatch.groundstation.analyse import OUTCOMES
from netcatch.groundstation.session_faults import FAULTS, MAX_RESTARTS, RESTARTABLE, FaultSchedule
from netcatch.groundstation.supervisor_states import RUNNING
from netcatch.layout import REPO, write_atomic


def python_module(module: str) -> list[str]:
    return [sys.executable, "-m", f"netcatch.groundstation.{module}"]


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


def parent_death_signal() -> None:
    """preexec_fn: the child gets SIGTERM when the launcher dies (PR_SET_PDEATHSIG, kept across exec), so no
    process outlives a session whose launcher was killed."""
    ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG = 1


def detach_terminal() -> None:
    """After SIGHUP the terminal is gone: writing to it would fail, so output goes to /dev/null from here on."""
    devnull = os.open(os.devnull, os.O_WRONLY)
    for fd in (1, 2):
        os.dup2(devnull, fd)
    os.close(devnull)


class SessionWatch:
    """The launcher's view of the session (NC_SUPERVISOR_STATE, NC_SUPERVISOR_EVENT): to time fault injections
    and to say in the progress line how far the session is and how its episodes ended."""

    def __init__(self, url: str) -> None:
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
    faults = FaultSchedule(args.inject, args.seed, args.inject_every_episode)
    injected: list[dict[str, typing.Any]] = []
    deaths: list[dict[str, typing.Any]] = []
    restarts: dict[str, int] = {}
    memory: dict[str, list[tuple[float, int]]] = {}
    last_memory = 0.0
    stop_sent_s = 0.0
    while supervisor.poll() is None:
        st = watch.state
        due = faults.due(st.episode, st.episode_time_s) if st is not None and st.state == RUNNING else []
        for fault in due:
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
