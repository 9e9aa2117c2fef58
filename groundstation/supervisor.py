"""The supervisor process: it alone decides the session state. It waits for every process's heartbeat, then
runs the episodes: reset (vehicle and evader to their spawns, held there settle_s while the estimator
converges; arming needs a valid, settled estimate), arm (an explicit request, retried until the firmware reports
ACTIVE), run (catch, crash and timeout judged at 100 Hz from the true states with the task's own rules, sim_c
nc_task_judge), end (disarm), next.
Every fault is an abort with one reaction, never a motor cut: stale mocap (the estimate's last frame older than
groundstation.mocap_stale_s, or the estimate invalid), a lost process (heartbeat older than heartbeat_timeout_s:
a process that died or hangs), the firmware leaving ACTIVE (an alarm). The episode is recorded as aborted with
the reason, then HOLD (no states go to the firmware, whose stale-input failsafe asks the airframe's board to land:
level, sink, motors off on the ground; a dead flight computer or link gives the board's own RX-loss land mode) for
hold_s, then LAND until the firmware reports its motors off (or the landing's time bound), then the next episode,
which re-arms explicitly once every process beats again (the launcher restarts a dead mocap, estimator or evader;
a process that stays lost for restart_wait_s ends the session, saying which).
SIGUSR1 is the kill switch, for a person only: kill request (motors off at once), latched; the session ends.
SIGUSR2 stops the session safely (the launcher's answer to SIGTERM/SIGHUP): a running episode is aborted and
landed as above, then the session ends without another episode.
Every decision is an NC_SUPERVISOR_EVENT; the state goes out on NC_SUPERVISOR_STATE at 10 Hz and on change.
"""

from __future__ import annotations

import argparse
import json
import signal
import time
import typing
from pathlib import Path

import numpy as np

from netcatch import contracts
from netcatch import params as params_mod
from netcatch.groundstation import process
from netcatch.groundstation import supervisor_states as ss
from netcatch.sim_c import bindings

REQUIRED = ("vehicle", "mocap", "estimator", "evader", "fc_link", "firmware")
REQUIRED_WITH_BETAFLIGHT = ("betaflight", "radio")  # `gs run --fc betaflight-sitl`: its SITL and the radio path
DONE_REASONS = contracts.DONE_REASONS  # JAX-free: the supervisor does not import training/
ARM_RETRY_S = 0.3
ARM_ATTEMPTS = 10
LANDED_HOLD_S = 0.5  # on the ground and still this long: landed (when the flight computer cannot say so)
RESTART_WAIT_S = 15.0  # a lost process has this long to beat again (the launcher restarts some) before arming
END_PAUSE_S = 0.3
STATE_HZ = 10.0


def load_spawns(path: Path, episodes: int) -> np.ndarray:
    """(episodes, 2, 4) spawns from a JSON list of [[x, y, z, yaw] pursuer, [...] evader]."""
    try:
        spawns = np.asarray(json.loads(path.read_text()), np.float64)
    except (OSError, ValueError) as exc:
        raise ValueError(f"spawn file {path}: {exc}") from exc
    if spawns.ndim != 3 or spawns.shape[1:] != (2, 4) or len(spawns) < episodes or not np.all(np.isfinite(spawns)):
        raise ValueError(f"spawn file {path}: need {episodes} finite [[x, y, z, yaw], [x, y, z, yaw]] entries, "
                         f"got an array of shape {spawns.shape}")
    return spawns


class SupervisorProcess(process.Process):
    name = "supervisor"
    tick_hz = 100.0

    def __init__(self, args: argparse.Namespace) -> None:
        super().__init__(args.lcm_url)
        p = params_mod.load(args.params)
        g = p.groundstation
        self.large = args.arena == "large"
        self.episodes_total = args.episodes
        if self.episodes_total < 1:
            raise ValueError(f"--episodes {self.episodes_total}: need at least one")
        self.spawns = load_spawns(Path(args.spawns), self.episodes_total)
        self.episode_s, self.settle_s = p.task.episode_s, g.settle_s
        self.mocap_stale_us = round(g.mocap_stale_s * 1e6)
        self.heartbeat_timeout_s, self.startup_timeout_s = g.heartbeat_timeout_s, args.startup_timeout_s
        self.dt_env_s = p.dt_env_s
        self.state, self.episode, self.armed = ss.IDLE, -1, False
        self.request, self.request_seq = ss.REQUEST_NONE, 0
        self.state_since = self.started = time.monotonic()
        self.arm_requested_s, self.arm_attempts = 0.0, 0
        self.episode_start_s = 0.0
        self.heartbeats: dict[str, tuple[float, typing.Any]] = {}
        self.truth: typing.Any = None
        self.evader: typing.Any = None
        self.before: np.ndarray | None = None
        self.fc_mode, self.fc_faults, self.fc_seen_s = -1, 0, 0.0
        self.hold_s = g.hold_s
        # LAND's bound when the firmware is silent: the board's land mode from the ceiling at its slowest sink
        fc = p.flight_controller
        slowest_sink = fc.descent_speed_m_s - abs(fc.climb_rate_estimate_error_m_s)
        self.land_timeout_s = p.arena(args.arena).height_m / slowest_sink + p.firmware.failsafe_touchdown_margin_s + 1.0
        self.stop_requested = ""
        self.last_mocap_utime, self.estimate_valid, self.estimate_settling = 0, False, False
        self.landed_height_m, self.landed_speed_m_s = p.firmware.landed_height_m, p.firmware.landed_speed_m_s
        self.down_since_s: float | None = None
        self.results: list[dict[str, typing.Any]] = []
        self.last_state_publish = 0.0
        self.required = REQUIRED + (REQUIRED_WITH_BETAFLIGHT if args.betaflight else ())
        self.betaflight, self.betaflight_armed = args.betaflight, False
        self.detail = "waiting for " + ", ".join(self.required)
        self.on("NC_HEARTBEAT", self.on_heartbeat)
        self.on("NC_VEHICLE_TRUTH", lambda m: setattr(self, "truth", m))
        self.on("NC_EVADER", lambda m: setattr(self, "evader", m))
        self.on("NC_POLICY_IO", self.on_policy_io)
        self.on("NC_ESTIMATE", self.on_estimate)
        self.on("NC_RC_FRAME", lambda m: setattr(self, "betaflight_armed", bool(m.armed)))
        signal.signal(signal.SIGUSR1, lambda *_: self.kill("kill switch"))
        signal.signal(signal.SIGUSR2, lambda *_: self.request_stop("stop requested"))

    # ---- inputs ----
    def on_heartbeat(self, msg: typing.Any) -> None:
        self.heartbeats[msg.process] = (time.monotonic(), msg)

    def on_policy_io(self, msg: typing.Any) -> None:
        self.fc_mode, self.fc_faults, self.fc_seen_s = msg.mode, msg.faults, time.monotonic()

    def fc_fresh(self, now_s: float) -> bool:
        """The firmware's mode was reported within the heartbeat timeout (a dead firmware's last word is not)."""
        return now_s - self.fc_seen_s <= self.heartbeat_timeout_s

    def on_estimate(self, msg: typing.Any) -> None:
        self.last_mocap_utime, self.estimate_valid = msg.last_mocap_utime, bool(msg.valid)
        self.estimate_settling = bool(msg.settling)
        down = (msg.valid and msg.position_m[2] < self.landed_height_m
                and float(np.linalg.norm(msg.velocity_m_s)) < self.landed_speed_m_s)
        self.down_since_s = (self.down_since_s or time.monotonic()) if down else None

    def landed_by_estimate(self, now_s: float) -> bool:
        """Mocap shows the pursuer on the ground and still for LANDED_HOLD_S (a dead flight computer reports no
        motors off; the board's own land detection has stopped its motors)."""
        return self.down_since_s is not None and now_s - self.down_since_s >= LANDED_HOLD_S

    # ---- outputs ----
    def event(self, kind: str, detail: str = "", value: float = 0.0) -> None:
        ev = self.message("NC_SUPERVISOR_EVENT")
        ev.episode, ev.kind, ev.detail, ev.value = self.episode, kind, detail, value
        self.publish("NC_SUPERVISOR_EVENT", ev)
        print(f"supervisor: episode {self.episode}: {kind} {detail}", flush=True)

    def publish_state(self, now_s: float) -> None:
        st = self.message("NC_SUPERVISOR_STATE")
        st.state, st.episode, st.episodes_total, st.armed = self.state, self.episode, self.episodes_total, self.armed
        st.episode_time_s = now_s - self.episode_start_s if self.state == ss.RUNNING else 0.0
        st.request, st.request_seq = self.request, self.request_seq
        self.publish("NC_SUPERVISOR_STATE", st)
        self.last_state_publish = now_s

    def set_state(self, state: int, now_s: float) -> None:
        self.state, self.state_since = state, now_s
        self.detail = f"{ss.NAMES[state]}, episode {self.episode} of {self.episodes_total}"
        self.publish_state(now_s)

    def make_request(self, request: int, now_s: float) -> None:
        self.request, self.request_seq = request, self.request_seq + 1
        self.armed = request == ss.REQUEST_ARM
        self.publish_state(now_s)

    def kill(self, why: str) -> None:
        now = time.monotonic()
        if self.state in (ss.KILLED, ss.DONE):
            return
        if self.state == ss.RUNNING:
            self.results.append({"episode": self.episode, "outcome": "aborted",
                                 "time_s": round(now - self.episode_start_s, 4), "detail": why})
            self.event("aborted", why, now - self.episode_start_s)
        self.event("kill", why)
        self.make_request(ss.REQUEST_KILL, now)
        self.set_state(ss.KILLED, now)

    def request_stop(self, why: str) -> None:
        """End the session safely: a running episode is aborted and landed first; no further episode."""
        if self.stop_requested or self.state in (ss.KILLED, ss.DONE):
            return
        self.stop_requested = why
        self.event("stop", why)
        if self.state == ss.RUNNING:
            self.end_episode("aborted", time.monotonic(), why)
        elif self.state in (ss.IDLE, ss.ARMING, ss.EPISODE_END):
            self.finish(time.monotonic())

    def finish(self, now_s: float) -> None:
        self.make_request(ss.REQUEST_DISARM, now_s)
        self.event("session_done", json.dumps(self.results))
        self.set_state(ss.DONE, now_s)

    # ---- the session ----
    def start_episode(self, index: int, now_s: float) -> None:
        self.episode = index
        reset = self.message("NC_EPISODE")
        reset.episode = index
        reset.pursuer_spawn, reset.evader_spawn = (list(map(float, s)) for s in self.spawns[index])
        self.publish("NC_EPISODE", reset)
        self.arm_attempts, self.before, self.fc_mode = 0, None, -1
        self.set_state(ss.ARMING, now_s)
        self.event("reset", json.dumps({"pursuer_spawn": reset.pursuer_spawn, "evader_spawn": reset.evader_spawn}))

    def end_episode(self, outcome: str, now_s: float, detail: str = "") -> None:
        t = now_s - self.episode_start_s
        self.results.append({"episode": self.episode, "outcome": outcome, "time_s": round(t, 4), "detail": detail})
        self.event(outcome, detail, t)
        if outcome == "aborted":
            self.set_state(ss.HOLD, now_s)
        else:
            self.make_request(ss.REQUEST_DISARM, now_s)
            self.set_state(ss.EPISODE_END, now_s)

    def lost_processes(self, now_s: float) -> list[str]:
        return [name for name in self.required
                if name not in self.heartbeats or now_s - self.heartbeats[name][0] > self.heartbeat_timeout_s]

    def judge(self, now_s: float) -> None:
        t, e = self.truth, self.evader
        if t is None or e is None or t.episode != self.episode or t.pinned:
            return
        after = np.concatenate([t.position_m, t.velocity_m_s, t.quaternion_wxyz, t.body_rate_rad_s,
                                t.motor_speed_rad_s, e.position_m, e.velocity_m_s, e.quaternion_wxyz,
                                e.body_rate_rad_s, np.zeros(4)])
        before, self.before = self.before, after
        if before is None:
            return
        reason, net_distance_m = bindings.judge(self.large, before.reshape(2, 17), after.reshape(2, 17))
        if reason != 0:
            self.end_episode(DONE_REASONS[reason], now_s, f"net distance {net_distance_m:.3f} m")

    def tick(self, now_s: float) -> None:
        if self.state == ss.IDLE:
            lost = self.lost_processes(now_s)
            if not lost:
                arena = "large" if self.large else "small"
                self.event("session_start", f"{self.episodes_total} episodes, arena {arena}")
                self.start_episode(0, now_s)
            elif now_s - self.started > self.startup_timeout_s:
                self.event("startup_failed", "no heartbeat from " + ", ".join(lost))
                self.set_state(ss.DONE, now_s)
            else:
                self.detail = "waiting for " + ", ".join(lost)
        elif self.state == ss.ARMING and self.lost_processes(now_s):
            lost = self.lost_processes(now_s)
            self.detail = "waiting for " + ", ".join(lost) + " to beat again"
            if now_s - self.state_since > RESTART_WAIT_S:
                self.event("watchdog", "lost " + ", ".join(lost) + f" for {RESTART_WAIT_S:.0f} s: the session ends")
                self.finish(now_s)
        elif self.state == ss.ARMING:
            ready = self.truth is not None and self.truth.episode == self.episode and self.estimate_valid
            if now_s - self.state_since >= self.settle_s and ready:
                # (through Betaflight, the episode runs once Betaflight too is armed: the radio reports it)
                if self.fc_mode == ss.FC_ACTIVE and self.request == ss.REQUEST_ARM and \
                        (self.betaflight_armed or not self.betaflight):
                    self.event("run")
                    self.episode_start_s = now_s
                    self.set_state(ss.RUNNING, now_s)
                elif self.request != ss.REQUEST_ARM or now_s - self.arm_requested_s > ARM_RETRY_S:
                    if self.arm_attempts >= ARM_ATTEMPTS:
                        self.event("arm_failed", f"the flight computer did not arm after {ARM_ATTEMPTS} requests "
                                                 f"(mode {self.fc_mode})")
                        self.make_request(ss.REQUEST_DISARM, now_s)
                        self.set_state(ss.DONE, now_s)
                        return
                    self.arm_attempts += 1
                    self.arm_requested_s = now_s
                    self.event("arm", f"request {self.arm_attempts}")
                    self.make_request(ss.REQUEST_ARM, now_s)
        elif self.state == ss.RUNNING:
            t = now_s - self.episode_start_s
            stale_us = process.utime_now() - self.last_mocap_utime
            lost = self.lost_processes(now_s)
            if stale_us > self.mocap_stale_us or not self.estimate_valid:
                why = ("mocap stale" if stale_us > self.mocap_stale_us else
                       "estimate re-acquiring" if self.estimate_settling else "estimate invalid")
                self.event("watchdog", f"{why}: last mocap frame {stale_us / 1e6:.3f} s ago", stale_us / 1e6)
                self.end_episode("aborted", now_s, why)
            elif lost:
                self.event("watchdog", "lost " + ", ".join(lost))
                self.end_episode("aborted", now_s, "lost " + ", ".join(lost))
            elif self.fc_mode != ss.FC_ACTIVE:
                name = ss.FC_MODE_NAMES[self.fc_mode] if 0 <= self.fc_mode < 5 else str(self.fc_mode)
                self.event("alarm", f"flight computer {name}, faults 0x{self.fc_faults:02x}")
                self.end_episode("aborted", now_s, f"flight computer {name}")
            else:
                self.judge(now_s)
                if self.state == ss.RUNNING and t >= self.episode_s:
                    self.end_episode("timeout", now_s)
        elif self.state == ss.HOLD and now_s - self.state_since >= self.hold_s:
            self.event("land", f"after holding {self.hold_s} s")
            self.set_state(ss.LAND, now_s)
        elif self.state == ss.LAND:
            motors_off = self.fc_mode in (ss.FC_MOTORS_OFF, ss.FC_DISARMED, ss.FC_KILLED) and self.fc_fresh(now_s)
            if motors_off or self.landed_by_estimate(now_s) or now_s - self.state_since > self.land_timeout_s:
                how = (f"flight computer {ss.FC_MODE_NAMES[self.fc_mode]}" if motors_off else
                       "on the ground by mocap" if self.landed_by_estimate(now_s) else
                       f"not confirmed within {self.land_timeout_s:.1f} s")
                self.event("landed", how)
                self.make_request(ss.REQUEST_DISARM, now_s)
                self.set_state(ss.EPISODE_END, now_s)
        elif self.state == ss.EPISODE_END and now_s - self.state_since >= END_PAUSE_S:
            if self.episode + 1 < self.episodes_total and not self.stop_requested:
                self.start_episode(self.episode + 1, now_s)
            else:
                self.finish(now_s)
        elif self.state == ss.KILLED and now_s - self.state_since >= END_PAUSE_S:
            # Latched: the session is over. The kill request went out with every control frame meanwhile.
            self.event("session_done", json.dumps(self.results))
            self.set_state(ss.DONE, now_s)
        elif self.state == ss.DONE and now_s - self.state_since >= END_PAUSE_S:
            self.stop()  # the launcher sees the supervisor exit and ends the session
        if now_s - self.last_state_publish >= 1.0 / STATE_HZ:
            self.publish_state(now_s)

    def stats(self) -> dict[str, typing.Any]:
        return {"state": ss.NAMES[self.state], "results": self.results}


def main(argv: list[str] | None = None) -> int:
    parser = process.base_parser(__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=1)
    parser.add_argument("--arena", default="small", choices=("small", "large"))
    parser.add_argument("--spawns", required=True, help="JSON file of [[pursuer x, y, z, yaw], [evader ...]] per "
                                                       "episode (the launcher writes the spawns of netcatch eval)")
    parser.add_argument("--startup-timeout-s", type=float, default=60.0)
    parser.add_argument("--betaflight", action="store_true",
                        help="the board is Betaflight: wait for its processes, and for it to arm")
    return process.main_of(SupervisorProcess, parser, argv)


if __name__ == "__main__":
    raise SystemExit(main())
