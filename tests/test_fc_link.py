"""nc_fc_link (firmware/ports/host/nc_fc_link_main.c): the flight-computer runtime as a host process on the
CAN link, python-can's `serial` framing over TCP (the byte stream of the Cortex-M4F's UART), driven from
here as the ground station drives it: can.Bus(interface="serial", channel="socket://127.0.0.1:PORT") and the
DBC's frames (groundstation/can/frames.py).

The behaviour tests run the ASan/UBSan build; one check runs the int8 build. Commands are compared with the
export's own reference (export/deployed.py: the JAX float kernel, the numpy twin of the int8 kernel) on the
observation of training/task.py observe, computed from the state exactly as the firmware decodes it.

Timing: the runtime steps on a complete state and on its own timer 1.5 periods after the last state, and a
state arriving within half a period of the previous step does not step again. Which of these happens
depends on when the frames arrive, so the lock-step sender below records its own send times and the reply
times and classifies each state from them, with bounds that hold whatever the machine's load: `clean` means
this process sent the state early enough that no timer step can have come before it and late enough that it
cannot have been merged with the previous one. Strict assertions (exactly one command per state, equal to the
reference) apply to a clean stream; a stream the sender itself delivered late is repeated (at most
ATTEMPTS times), never judged. Nothing asserts a latency.
"""

from __future__ import annotations

import itertools
import json
import os
import queue
import re
import shutil
import signal
import socket
import struct
import subprocess
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import can
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from netcatch.export import deployed
from netcatch.groundstation import session_launch
from netcatch.groundstation.can import frames
from netcatch.training import quadrotor, task

from . import realtime
from .conftest import REPO

FIRMWARE = REPO / "build" / "firmware"
EXPORT = REPO / "build" / "export"
SAN = FIRMWARE / "float" / "host-sanitize" / "nc_fc_link"
M4F = FIRMWARE / "float" / "m4f" / "nc_fc_link.elf"
ATTEMPTS = 3
MODE_DISARMED, MODE_ACTIVE, MODE_FAILSAFE, MODE_MOTORS_OFF, MODE_KILLED = range(5)
FAULT_STALE, FAULT_KILL = 0x01, 0x10
ARM, DISARM, KILL = 1, 2, 3
THRUST_Q, RATE_Q = 0.02, 0.002  # FC_COMMAND scales (netcatch.dbc)
WAIT_S = 5.0  # generous: any single reply


@pytest.fixture(scope="module")
def db():
    subprocess.run(["make", "-s", "firmware"], cwd=REPO, check=True, capture_output=True, timeout=900)
    return frames.database()


@pytest.fixture(scope="module")
def period(params) -> float:
    return params.firmware.control_period_s


# ----------------------------------------------------------------------------------------------
# The firmware process and the ground side
# ----------------------------------------------------------------------------------------------


class FcLink:
    """One nc_fc_link process on a free port; its stderr is collected by a thread."""

    def __init__(self, binary: Path, tmp_path: Path) -> None:
        self.stats_path = tmp_path / f"stats_{time.monotonic_ns()}.json"
        self.proc = subprocess.Popen([binary, "--port", "0", "--stats-file", self.stats_path],
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.stderr: list[str] = []
        self.port = 0
        for _ in range(20):
            line = self.proc.stderr.readline()
            self.stderr.append(line)
            m = re.search(r"listening on [\d.]+:(\d+)", line)
            if m:
                self.port = int(m.group(1))
                break
        assert self.port, "".join(self.stderr)
        self._thread = threading.Thread(target=lambda: self.stderr.extend(self.proc.stderr), daemon=True)
        self._thread.start()

    def connect(self, db) -> Ground:
        return Ground(db, self.port)

    def stop(self, sig: int = signal.SIGTERM) -> tuple[int, dict, dict]:
        """Signal, wait; (exit status, stats from stdout, stats from the file)."""
        self.proc.send_signal(sig)
        out, _ = self.proc.communicate(timeout=30)
        self._thread.join(timeout=5)
        err = "".join(self.stderr)
        assert "ERROR: AddressSanitizer" not in err and "runtime error" not in err, err[-3000:]
        from_file = json.loads(self.stats_path.read_text()) if self.stats_path.exists() else {}
        return self.proc.returncode, json.loads(out), from_file

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()


@dataclass
class Pair:
    """One control step as received: FC_COMMAND then FC_STATUS, decoded (and checked) by cantools."""

    t: float
    command: dict
    status: dict


class Ground:
    """The ground side: python-can SerialBus over socket://, a reader thread that pairs command and status."""

    def __init__(self, db, port: int) -> None:
        self.db = db
        self.bus = can.Bus(interface="serial", channel=f"socket://127.0.0.1:{port}", timeout=0.05)
        # python-can writes one frame per write(): without TCP_NODELAY Nagle holds the later ones back.
        self.bus._ser._socket.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.stats = frames.LinkStats()
        self.pairs: queue.Queue[Pair] = queue.Queue()
        self.frames_seen = 0
        self.read_errors = 0
        self.last: Pair | None = None  # the last pair handed out
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()
        self.counter = 0
        self.control_counter = 0
        self.token = 0  # the latest FC_STATUS ARM_TOKEN (0: none yet)
        self.controls: list[tuple[int, bytes]] = []  # every GS_CONTROL frame sent, for replays

    def _read(self) -> None:
        command = None
        while not self._stop.is_set():
            try:
                msg = self.bus.recv(0.05)
            except (can.CanError, ValueError, OSError, struct.error, TypeError) as exc:
                # python-can's serial reader raises on a half-read frame (it then resynchronises on the next
                # 0xAA); a closed connection ends the reader.
                if self._stop.is_set() or "disconnected" in str(exc) or not self.bus._ser.is_open:
                    return
                self.read_errors += 1
                continue
            if msg is None:
                continue
            t = time.monotonic()
            self.frames_seen += 1
            values = frames.decode(self.db, msg.arbitration_id, bytes(msg.data), self.stats)
            if values is None:
                continue
            if msg.arbitration_id == self.db.get_message_by_name("FC_COMMAND").frame_id:
                command = (t, values)
            elif msg.arbitration_id == self.db.get_message_by_name("FC_STATUS").frame_id:
                self.token = int(values["ARM_TOKEN"])
                if command:
                    self.pairs.put(Pair(command[0], command[1], values))
                    command = None

    def write(self, raw: bytes) -> None:
        self.bus._ser.write(raw)

    def send(self, frame_id: int, data: bytes) -> None:
        self.bus.send(can.Message(arbitration_id=frame_id, data=data, is_extended_id=False))

    def send_state(self, state: dict, counter: int | None = None) -> tuple[float, float]:
        """The five state frames; (time before the last write, time after it)."""
        counter = self.counter if counter is None else counter
        self.counter = counter + 1
        payloads = state_payloads(self.db, state, counter)
        for frame_id, data in payloads[:-1]:
            self.send(frame_id, data)
        s5 = time.monotonic()
        self.send(*payloads[-1])
        return s5, time.monotonic()

    def control(self, request: int, token: int | None = None) -> tuple[int, bytes]:
        """A GS_CONTROL request echoing `token` (default: the latest FC_STATUS's; an ARM or DISARM waits for the
        firmware's first one). Returns the frame sent, for replays."""
        if token is None and request in (ARM, DISARM):
            deadline = time.monotonic() + WAIT_S
            while self.token == 0 and time.monotonic() < deadline:
                time.sleep(0.001)
        values = {"REQUEST": request, "ARM_TOKEN": self.token if token is None else token, "SESSION_STATE": 0,
                  "EPISODE": 0, "HEARTBEAT": self.control_counter % 256}
        frame = (self.db.get_message_by_name("GS_CONTROL").frame_id,
                 frames.encode(self.db, "GS_CONTROL", values, self.control_counter))
        self.send(*frame)
        self.control_counter += 1
        self.controls.append(frame)
        return frame

    def token_after(self, old: int) -> int:
        """Waits for FC_STATUS to show a token other than `old` (the firmware took a request); returns it."""
        deadline = time.monotonic() + WAIT_S
        while self.token == old:
            assert time.monotonic() < deadline, f"the token stayed {old}"
            time.sleep(0.001)
        return self.token

    def next_pair(self, timeout: float = WAIT_S) -> Pair:
        self.last = self.pairs.get(timeout=timeout)
        return self.last

    def drain(self) -> list[Pair]:
        out = []
        while True:
            try:
                out.append(self.pairs.get_nowait())
            except queue.Empty:
                self.last = out[-1] if out else self.last
                return out

    def until(self, predicate, timeout: float = WAIT_S) -> list[Pair]:
        """Pairs up to and including the first that satisfies predicate."""
        got, deadline = [], time.monotonic() + timeout
        while True:
            got.append(self.next_pair(timeout=max(0.0, deadline - time.monotonic())))
            if predicate(got[-1]):
                return got

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        self.bus.shutdown()


# ----------------------------------------------------------------------------------------------
# States, as the firmware sees them, and the reference command
# ----------------------------------------------------------------------------------------------


def random_states(rng: np.random.Generator, n: int) -> list[dict]:
    """Pursuer and evader inside the small arena, moderate speeds, tilted attitudes of any yaw."""
    states = []
    for _ in range(n):
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        angle = rng.uniform(0, 0.6)
        yaw = rng.uniform(-np.pi, np.pi)
        tilt = np.concatenate([[np.cos(angle / 2)], np.sin(angle / 2) * axis])
        yawq = np.array([np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)])
        w1, x1, y1, z1 = yawq
        w2, x2, y2, z2 = tilt
        q = np.array([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                      w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2])
        states.append({"p": rng.uniform([-3.5, -3.5, 0.5], [3.5, 3.5, 4.5]), "v": rng.normal(0, 1.5, 3), "q": q,
                       "op": rng.uniform([-3, -3, 0.5], [3, 3, 4.5]), "ov": rng.normal(0, 1.5, 3)})
    return states


def state_payloads(db, state: dict, counter: int) -> list[tuple[int, bytes]]:
    q = state["q"] if state["q"][0] >= 0 else -state["q"]
    values = {"GS_OWN_POSITION": dict(zip(("PX", "PY", "PZ"), state["p"], strict=True)),
              "GS_OWN_VELOCITY": dict(zip(("VX", "VY", "VZ"), state["v"], strict=True)),
              "GS_OWN_ATTITUDE": dict(zip(("QX", "QY", "QZ"), q[1:], strict=True)),
              "GS_OPPONENT_POSITION": dict(zip(("PX", "PY", "PZ"), state["op"], strict=True)),
              "GS_OPPONENT_VELOCITY": dict(zip(("VX", "VY", "VZ"), state["ov"], strict=True))}
    return [(db.get_message_by_name(n).frame_id, frames.encode(db, n, {k: float(x) for k, x in v.items()}, counter))
            for n, v in values.items()]


def firmware_view(db, state: dict) -> np.ndarray:
    """The 16 floats (p, v, q wxyz, opponent p, v) the firmware decodes from the frames: cantools' scaled
    values rounded to float32, w restored in float32 as core/nc_can.c does."""
    decoded = {db.get_message_by_frame_id(i).name: db.decode_message(i, d, decode_choices=False)
               for i, d in state_payloads(db, state, 0)}
    f32 = lambda name, keys: np.float32([decoded[name][k] for k in keys])  # noqa: E731
    xyz = f32("GS_OWN_ATTITUDE", ("QX", "QY", "QZ"))
    w2 = np.float32(1) - (xyz[0] * xyz[0] + xyz[1] * xyz[1] + xyz[2] * xyz[2])
    w = np.sqrt(np.maximum(w2, np.float32(0)))
    return np.concatenate([f32("GS_OWN_POSITION", ("PX", "PY", "PZ")), f32("GS_OWN_VELOCITY", ("VX", "VY", "VZ")),
                           np.float32([w]), xyz, f32("GS_OPPONENT_POSITION", ("PX", "PY", "PZ")),
                           f32("GS_OPPONENT_VELOCITY", ("VX", "VY", "VZ"))]).astype(np.float32)


class Reference:
    """The export's own reference on task.observe of the decoded state (pursuer's view, small arena)."""

    def __init__(self, params, variant: str) -> None:
        self.policy = deployed.ExportedPolicy(EXPORT / variant, "pursuer", params, "small")

        def obs(s):
            drones = quadrotor.make_state(params, position_m=jnp.stack([s[0:3], s[10:13]]),
                                          velocity_m_s=jnp.stack([s[3:6], s[13:16]]),
                                          quaternion_wxyz=jnp.stack([s[6:10], jnp.asarray([1.0, 0, 0, 0])]))
            return task.observe(params, params.arena_small, drones)[task.PURSUER]

        self.obs = jax.jit(jax.vmap(obs))

    def __call__(self, db, states: list[dict]) -> np.ndarray:
        view = np.stack([firmware_view(db, s) for s in states])
        return np.asarray(self.policy.command(self.obs(jnp.asarray(view))), np.float64)


@pytest.fixture(scope="module")
def reference_float(params, db):
    return Reference(params, "float")


def command_vector(pair: Pair) -> np.ndarray:
    c = pair.command
    return np.array([c["THRUST"], c["WX"], c["WY"], c["WZ"]])


# ----------------------------------------------------------------------------------------------
# The lock-step sender and the judgement of its slots
# ----------------------------------------------------------------------------------------------


def matches(pair: Pair, expected: np.ndarray) -> bool:
    """The command equals expected within the frame's rounding (half a step, and a hair for the reference's
    last-ulp differences from the C kernel)."""
    tol = np.array([THRUST_Q, RATE_Q, RATE_Q, RATE_Q]) / 2 + 1e-5
    return bool(np.all(np.abs(command_vector(pair) - expected) <= tol))


@dataclass
class Slot:
    state: dict
    s5: float  # just before the write of the state's last frame (time.monotonic: CLOCK_MONOTONIC)
    e5: float  # just after it
    extras: list[Pair]  # pairs that arrived after the previous slot's reply and before this send
    pair: Pair  # the first pair after this send
    expected: np.ndarray | None = None  # the reference command for this state
    own: bool = False  # established: `pair` is the step on this very state (judge)
    on_time: bool = False  # established: ... and the only step since the previous state's (judge)


@dataclass
class Stream:
    slots: list[Slot]

    def pairs(self) -> list[Pair]:
        return [p for s in self.slots for p in (*s.extras, s.pair)]

    def summary(self, period: float) -> str:
        """Per state: O own, T on time, . neither; then the send delays (ms after the previous send)."""
        flags = "".join("T" if s.on_time else "O" if s.own else "." for s in self.slots)
        gaps = [f"{(b.s5 - a.s5) * 1e3:.1f}" for a, b in itertools.pairwise(self.slots)]
        rtts = [f"{(s.pair.t - s.s5) * 1e3:.1f}" for s in self.slots]
        modes = "".join(str(s.pair.status["MODE"]) for s in self.slots)
        return f"{flags} modes {modes} period {period * 1e3:.0f} ms, sends {' '.join(gaps)}, replies {' '.join(rtts)}"

    def rtt_ms(self) -> np.ndarray:
        """From the write of each on-time state's last frame to its command's arrival here."""
        return np.array([(s.pair.t - s.s5) * 1e3 for s in self.slots if s.on_time])


def stream(ground: Ground, states: list[dict], period: float, before=None, arm_first: bool = False) -> Stream:
    """One state per control period: each written one period after the previous one (a ground station's own
    100 Hz; the runtime locks to it), after the previous reply, and at least 3/4 of a period after that reply.
    The last rule keeps a late reply (a state the runtime took without a step of its own, answered by the
    timer step 1.5 periods later) from being followed at once by a state that would again fall within half
    a period of that step, and so on. The first state goes 3/4 of a period after the last step seen (that may
    be a timer step of a free-running grid). before(k) may write frames first; arm_first sends the arm request
    right after the first state."""
    slots: list[Slot] = []
    for k, state in enumerate(states):
        if slots:
            target = max(slots[-1].s5 + period, slots[-1].pair.t + 0.75 * period)
        else:
            target = ground.last.t + 0.75 * period if ground.last is not None else 0.0
        while (left := target - time.monotonic()) > 0:
            time.sleep(left)
        extras = ground.drain()
        if before is not None:
            before(k)
        s5, e5 = ground.send_state(state)
        if arm_first and k == 0:
            ground.control(ARM)
        slots.append(Slot(state, s5, e5, extras, ground.next_pair()))
    return Stream(slots)


def judge(result: Stream, expected: np.ndarray, period: float, previous: np.ndarray | None = None,
          bounded_transit: bool = True) -> Stream:
    """What this process can establish from its own clocks (CLOCK_MONOTONIC, shared with the firmware) and the
    commands, whatever the machine's load:

    own(k): the reply is ACTIVE, its command is no earlier state's (`previous`: states before the stream), and
      it came back before s5(k) + 1.5 T. Every step before state k was taken flies an earlier state, and the
      runtime's timer deadline after taking state k is >= s5(k) + 1.5 T; so the reply is the step on state k.
    on_time(k): own(k-1); state k written >= T/2 after the reply to k-1 arrived (so more than T/2 after that
      step: never merged with it); and completely written before s5(k-1) + 1.5 T (the runtime's deadline after
      stepping on k-1 is no earlier, and it drains its socket again after a deadline before a timer step; a
      state already there is never overtaken). Then the next step is on state k, and nothing in between.
      This needs a state written to be readable by the firmware at once (a loopback socket): not so through
      QEMU's UART, which moves the stream a byte at a time (bounded_transit=False: own only).
    """
    for k, slot in enumerate(result.slots):
        slot.expected = expected[k]
        earlier = list(expected[:k]) + ([] if previous is None else list(previous))
        slot.own = (k > 0 or previous is not None) and (
            slot.pair.status["MODE"] == MODE_ACTIVE and slot.pair.t < slot.s5 + 1.5 * period
            and not any(matches(slot.pair, e) for e in earlier))
        if k > 0 and bounded_transit:
            last = result.slots[k - 1]
            slot.on_time = last.own and slot.s5 >= last.pair.t + period / 2 and slot.e5 < last.s5 + 1.5 * period
    return result


def check_stream(result: Stream, label: str, previous: np.ndarray | None = None) -> int:
    """Every reply of the stream: one step each (consecutive heartbeats), ACTIVE ones fly the state sent or an
    earlier one; a reply established as the step on its state equals its reference, and a state established
    on time got exactly one command. Returns the number of states on time."""
    pairs = result.pairs()
    beats = [p.status["HEARTBEAT"] for p in pairs]
    assert all((b - a) % 256 == 1 for a, b in itertools.pairwise(beats)), f"{label}: {beats}"
    known = [] if previous is None else list(previous)
    for k, slot in enumerate(result.slots):
        known.append(slot.expected)
        for p in (*slot.extras, slot.pair):
            if p.status["MODE"] == MODE_ACTIVE:
                assert p.command["MOTORS_ENABLED"] == 1
                assert any(matches(p, e) for e in known), f"{label} state {k}: {command_vector(p)} flies no state"
        if slot.own or slot.on_time:
            assert slot.pair.status["MODE"] == MODE_ACTIVE, f"{label} state {k}: {slot.pair.status}"
            assert matches(slot.pair, slot.expected), (
                f"{label} state {k}: command {command_vector(slot.pair)} != reference {slot.expected}")
        if slot.on_time:
            assert slot.extras == [], f"{label} state {k}: a step without a state before it"
    return sum(s.on_time for s in result.slots)


def run_clean(fc_factory, db, period, states, reference, label):
    """Start a process, arm, stream `states` and check them. The stream counts when (nearly) every state was
    on time, the last included; else it is repeated in a fresh process: a sender that could not keep the
    control period says nothing about the firmware."""
    expected = reference(db, states)
    stalls: list[str] = []  # per failed attempt: how the machine failed to keep time, if it did
    for attempt in range(ATTEMPTS):
        fc = fc_factory()
        ground = fc.connect(db)
        with realtime.StallWitness() as witness:
            try:
                result = judge(stream(ground, states, period, arm_first=True), expected, period)
                on_time = check_stream(result, label)
            except BaseException:
                ground.close()
                fc.kill()
                raise
        judged = len(states) - 2  # state 0 arms, state 1 follows a reply that is not yet ACTIVE
        if on_time >= judged - max(2, judged // 10) and result.slots[-1].on_time:
            rtt = result.rtt_ms()
            print(f"{label}: {on_time} of {judged} judged states (of {len(states)}) on time, one command each, "
                  f"equal to the reference; state->command round trip median {np.median(rtt):.3f} ms, max "
                  f"{rtt.max():.3f} ms (attempt {attempt + 1})")
            return fc, ground, result
        stalls.append(witness.disturbance(period * 1e3))
        print(f"{label}: the sender kept the period for {on_time} of {judged} states (attempt {attempt + 1}; "
              f"the machine: {stalls[-1] or 'kept time'}): {result.summary(period)}")
        ground.close()
        fc.kill()
    if all(stalls):
        pytest.skip(f"{label}: in each of {ATTEMPTS} attempts the machine did not keep time ({stalls}) and the "
                    "sender could not keep the period: the stream was not judged")
    pytest.fail(f"{label}: the sender could not keep the control period in {ATTEMPTS} attempts")


def fly_armed(ground, db, states, period, reference, label):
    """Arm and stream `states`: each one's command equals the reference and every state after the arm's flies
    ACTIVE. A stream that fell out of ACTIVE while the machine stalled for a control period or more (the sender
    fell silent: the firmware failed safe, as it must) is armed and flown again; with no such stall it fails."""
    stalls: list[str] = []
    for attempt in range(ATTEMPTS):
        with realtime.StallWitness() as witness:
            result = judge(stream(ground, states, period, arm_first=True), reference(db, states), period)
        check_stream(result, label)
        if all(slot.pair.status["MODE"] == MODE_ACTIVE for slot in result.slots[1:]):
            return result
        stalls.append(witness.disturbance(period * 1e3))
        modes = [slot.pair.status["MODE"] for slot in result.slots]
        assert stalls[-1], f"{label}: out of ACTIVE while the machine kept time: modes {modes}"
        print(f"{label}: out of ACTIVE (modes {modes}) while the machine did not keep time ({stalls[-1]}, attempt "
              f"{attempt + 1}): armed again")
    pytest.skip(f"{label}: in each of {ATTEMPTS} attempts the machine did not keep time ({stalls}) and the stream "
                "fell out of ACTIVE: not judged")


@pytest.fixture
def fc_san(tmp_path):
    started: list[FcLink] = []

    def start(binary: Path = SAN) -> FcLink:
        started.append(FcLink(binary, tmp_path))
        return started[-1]

    yield start
    for fc in started:
        fc.kill()


# ----------------------------------------------------------------------------------------------
# Tests
# ----------------------------------------------------------------------------------------------


def test_help_and_selftest_report(db, tmp_path):
    out = subprocess.run([SAN, "--help"], capture_output=True, text=True, timeout=30)
    assert out.returncode == 0 and "--port" in out.stdout and "--stats-file" in out.stdout
    assert subprocess.run([SAN], capture_output=True, text=True, timeout=30).returncode == 2
    fc = FcLink(SAN, tmp_path)
    try:
        assert re.search(r"selftest ok worst 0 variant float", fc.stderr[0]), fc.stderr
    finally:
        fc.kill()


def test_every_state_gets_its_command_then_stale_input_fails_safe(db, params, period, reference_float, fc_san):
    """(a) 100 states at the control rate: one FC_COMMAND each, equal to the reference, mode ACTIVE.
    (b) then silence: failsafe from the runtime's own timer steps within stale_input_periods, and it stays
    failsafe when states resume until an explicit arm."""
    states = random_states(np.random.default_rng(10), 100)
    fc, ground, result = run_clean(fc_san, db, period, states, reference_float, "float (ASan/UBSan)")
    stale = params.firmware.stale_input_periods
    # (b) No more states: the commands from the last state's (its own step: on time) to the first failsafe.
    after = ground.until(lambda p: p.status["MODE"] == MODE_FAILSAFE)
    commands = [result.slots[-1].pair, *after]
    assert stale <= len(commands) <= stale + 1, [p.status for p in commands]
    assert after[-1].status["FAULTS"] & FAULT_STALE
    np.testing.assert_allclose(command_vector(after[-1]), [params.sim.gravity_m_s2, 0, 0, 0],
                               atol=THRUST_Q / 2 + 1e-5)
    assert after[-1].command["MOTORS_ENABLED"] == 1
    # States resume: the mode stays failsafe (hover, or motors off once the hover time is over).
    resumed = stream(ground, random_states(np.random.default_rng(11), 20), period)
    for p in resumed.pairs():
        assert p.status["MODE"] in (MODE_FAILSAFE, MODE_MOTORS_OFF), p.status
        assert command_vector(p)[1:].tolist() == [0, 0, 0]
    # An explicit arm flies the policy again.
    again = random_states(np.random.default_rng(12), 20)
    result = fly_armed(ground, db, again, period, reference_float, "re-armed")
    assert ground.stats.dropped == 0
    ground.close()
    rc, stats, from_file = fc.stop()
    assert rc == 0 and stats == from_file
    assert stats["steps"] == stats["steps_input"] + stats["steps_timer"] and stats["steps_timer"] > 0
    assert stats["rx"]["dropped"] == 0 and stats["framing_errors"] == 0
    print(f"stats: steps {stats['steps']} (input {stats['steps_input']}, timer {stats['steps_timer']}), "
          f"states taken without a step of their own {stats['states_absorbed']}")


def test_kill_disables_motors_at_once_and_is_latched(db, period, reference_float, fc_san):
    """(c) The kill request: motors off in the very next command, mode KILLED, a later arm refused."""
    states = random_states(np.random.default_rng(20), 20)
    fc, ground, result = run_clean(fc_san, db, period, states, reference_float, "before kill")
    # The kill goes just before the second state of a stream: the step that state triggers is the next one.
    kill_states = random_states(np.random.default_rng(21), 4)
    killed = judge(stream(ground, kill_states, period, before=lambda k: ground.control(KILL) if k == 1 else None),
                   reference_float(db, kill_states), period, previous=np.stack([s.expected for s in result.slots]))
    # Whatever the timing: command and status of one step are one pair, so every step after the runtime took
    # the kill reports KILLED; none of them, and none after, has the motors on.
    after_kill = [p for slot in killed.slots[1:] for p in (*slot.extras, slot.pair)]
    modes = [p.status["MODE"] for p in after_kill]
    first = modes.index(MODE_KILLED)
    assert set(modes[:first]) <= {MODE_ACTIVE} and set(modes[first:]) == {MODE_KILLED}, modes
    for p in after_kill[first:]:
        assert p.status["FAULTS"] & FAULT_KILL
        assert p.command["MOTORS_ENABLED"] == 0 and command_vector(p).tolist() == [0, 0, 0, 0]
    if killed.slots[1].on_time:  # the very step of the state after the kill request is already killed
        assert first == 0
    print(f"kill: the next step killed (on time: {killed.slots[1].on_time}), {first} step(s) in between")
    # Arm again with fresh states: refused, the kill is latched.
    later = stream(ground, random_states(np.random.default_rng(25), 10), period, arm_first=True)
    for p in later.pairs():
        assert p.status["MODE"] == MODE_KILLED and p.command["MOTORS_ENABLED"] == 0
    ground.close()
    rc, stats, _ = fc.stop(signal.SIGINT)
    assert rc == 0 and stats["mode_name"] == "killed" and stats["faults"] & FAULT_KILL


def serial_frame(frame_id: int, data: bytes, dlc: int | None = None, end: int = 0xBB) -> bytes:
    dlc = len(data) if dlc is None else dlc
    return b"\xaa" + struct.pack("<IBI", 1234, dlc, frame_id) + data + bytes([end])


def no_sof(rng: np.random.Generator, n: int) -> bytes:
    """n random bytes without 0xAA (nothing the parser could take for a frame start)."""
    return bytes(int(b) for b in rng.choice([x for x in range(256) if x != 0xAA], n))


def junk_frames(rng: np.random.Generator, good: list[tuple[int, bytes]]) -> bytes:
    """50 garbage bytes, two broken framings, a bad checksum, a repeat (duplicate counter) of good[0], an unknown
    id, an extended id, a wrong DLC: 87 skipped bytes, 2 framing errors, 5 frames dropped by the codec."""
    pos_id, vel_id = good[0][0], good[1][0]
    return (no_sof(rng, 50)
            + serial_frame(pos_id, no_sof(rng, 9))  # DLC 9: a framing error, then 19 bytes skipped
            + serial_frame(pos_id, no_sof(rng, 8), end=0x00)  # no 0xBB: a framing error, then 18 skipped
            + serial_frame(pos_id, bytes([good[0][1][0] ^ 0x40]) + good[0][1][1:])  # bad checksum
            + serial_frame(*good[0])  # the same counter again
            + serial_frame(0x300, good[2][1])  # unknown id
            + serial_frame(0x80000000 | pos_id, good[0][1])  # python-can's extended-id flag: not the frame set
            + serial_frame(vel_id, good[1][1][:7]))  # DLC 7


def test_garbage_and_bad_frames_are_counted_and_survived(db, period, reference_float, fc_san):
    """(d) Garbage bytes, broken framing, a bad checksum, a duplicate counter, unknown ids, a wrong DLC: counted
    (FC_STATUS RX_DROPPED and the stats), nothing acted on, valid states still answered; then a random byte
    blast through the sanitised parser."""
    states = random_states(np.random.default_rng(30), 10)
    fc, ground, result = run_clean(fc_san, db, period, states, reference_float, "before garbage")
    rng = np.random.default_rng(31)
    ground.write(junk_frames(rng, state_payloads(db, states[-1], ground.counter - 1)))
    valid = random_states(np.random.default_rng(32), 10)
    before = np.stack([s.expected for s in result.slots])
    after = judge(stream(ground, valid, period), reference_float(db, valid), period, previous=before)
    check_stream(after, "after garbage", previous=before)  # a step on its own timer flies the last state before
    assert all(p.status["MODE"] == MODE_ACTIVE for p in after.pairs())
    assert after.slots[-1].pair.status["RX_DROPPED"] == 5
    # 20 kB of random bytes (any byte, 0xAA included), then zeros that resolve any half frame.
    ground.write(rng.integers(0, 256, 20_000, dtype=np.uint8).tobytes() + bytes(64))
    blast = stream(ground, random_states(np.random.default_rng(33), 10), period)
    assert blast.slots[-1].pair.status["MODE"] in (MODE_ACTIVE, MODE_FAILSAFE, MODE_MOTORS_OFF)
    assert fc.proc.poll() is None
    ground.close()
    rc, stats, from_file = fc.stop()
    assert rc == 0 and stats == from_file
    assert stats["framing_errors"] >= 2 and stats["bytes_skipped"] >= 50 + 19 + 18
    rx = stats["rx"]
    assert rx["bad_length"] >= 1 and rx["bad_checksum"] >= 1 and rx["duplicate_counter"] >= 1
    assert rx["unknown_id"] >= 2
    print(f"after the blast: frames {stats['frames_received']}, framing errors {stats['framing_errors']}, "
          f"bytes skipped {stats['bytes_skipped']}, rx {rx}")


def test_garbage_counts_are_exact(db, fc_san):
    """The counts of (d) without the random blast: every broken frame lands in exactly one counter."""
    fc = fc_san()
    ground = fc.connect(db)
    rng = np.random.default_rng(34)
    good = state_payloads(db, random_states(rng, 1)[0], 7)
    ground.write(b"".join(serial_frame(*f) for f in good) + junk_frames(rng, good))
    ground.until(lambda p: p.status["RX_DROPPED"] == 5)
    ground.close()
    rc, stats, _ = fc.stop()
    assert rc == 0
    assert (stats["framing_errors"], stats["bytes_skipped"]) == (2, 50 + 19 + 18)
    rx = stats["rx"]
    assert (rx["bad_checksum"], rx["duplicate_counter"], rx["unknown_id"], rx["bad_length"]) == (1, 1, 2, 1)
    assert rx["stale_counter"] == rx["bad_token"] == 0
    assert rx["received"] == 5 and rx["states_completed"] == 1
    assert stats["frames_received"] == 5 + 5


def test_older_and_far_ahead_state_sets_are_dropped_while_flying(db, period, reference_float, fc_san):
    """Flying (ACTIVE), between two states of the live stream: a state set with an older counter than the last
    (a late or replayed set) and two far-ahead sets in a row (no resynchronisation while the motors are on) are
    dropped: no command flies them, the live stream goes on with one command per state, and the 15 frames come
    back in FC_STATUS RX_DROPPED and the stats as stale counters."""
    states = random_states(np.random.default_rng(80), 10)
    fc, ground, result = run_clean(fc_san, db, period, states, reference_float, "before the stale sets")
    stale, more = random_states(np.random.default_rng(81), 3), random_states(np.random.default_rng(82), 10)
    w = frames.counter_window(db)

    def inject(k: int) -> None:
        if k == 1:
            last = ground.counter - 1
            for state, counter in zip(stale, (last - 3, last + w + 1, last + w + 2), strict=True):
                ground.send_state(state, counter=counter % 256)
            ground.counter = last + 1

    previous = np.stack([s.expected for s in result.slots])
    after = judge(stream(ground, more, period, before=inject), reference_float(db, more), period, previous=previous)
    check_stream(after, "after the stale sets", previous=previous)  # ACTIVE commands fly live states only
    assert all(p.status["MODE"] == MODE_ACTIVE for p in after.pairs())
    stale_reference = reference_float(db, stale)
    assert not any(matches(p, e) for p in after.pairs() for e in stale_reference)
    assert after.slots[-1].pair.status["RX_DROPPED"] == 15
    ground.close()
    rc, stats, _ = fc.stop()
    assert rc == 0
    rx = stats["rx"]
    assert (rx["stale_counter"], rx["duplicate_counter"], rx["resyncs"], rx["dropped"]) == (15, 0, 0, 15)
    assert rx["states_completed"] == len(states) + len(more)


def test_a_replayed_arm_after_a_disarm_does_not_rearm(db, period, reference_float, fc_san):
    """Armed with the token FC_STATUS showed, then disarmed with the next one: the recorded arm frame replayed
    as it was (its counter is behind: stale), and re-sent with a fresh counter and its old token, or the token
    the disarm used (refused: not the current token), leave the runtime disarmed while states keep coming; the
    three are counted (RX_DROPPED, stats). An arm echoing the current token flies again."""
    states = random_states(np.random.default_rng(90), 10)
    fc, ground, _ = run_clean(fc_san, db, period, states, reference_float, "before the disarm")
    arm = ground.controls[-1]
    t0 = int(db.decode_message(*arm)["ARM_TOKEN"])
    t1 = ground.token
    assert db.decode_message(*arm)["REQUEST"] == ARM and t0 != 0 and t1 not in (0, t0)
    ground.control(DISARM)
    t2 = ground.token_after(t1)
    assert ground.until(lambda p: p.status["MODE"] == MODE_DISARMED)[-1].command["MOTORS_ENABLED"] == 0
    ground.send(*arm)
    ground.control(ARM, token=t0)
    ground.control(ARM, token=t1)
    later = stream(ground, random_states(np.random.default_rng(91), 10), period)
    for p in later.pairs():
        assert p.status["MODE"] == MODE_DISARMED and p.command["MOTORS_ENABLED"] == 0, p.status
    assert later.slots[-1].pair.status["RX_DROPPED"] == 3 and ground.token == t2
    again = random_states(np.random.default_rng(92), 10)
    fly_armed(ground, db, again, period, reference_float, "armed again")
    ground.close()
    rc, stats, _ = fc.stop()
    assert rc == 0
    rx = stats["rx"]
    assert (rx["stale_counter"], rx["bad_token"], rx["duplicate_counter"], rx["dropped"]) == (1, 2, 0, 3)


def test_fc_link_echoes_the_token_and_relays_the_heartbeat_at_10_hz(db, fc_san):
    """groundstation/fc_link.py itself (over memq://, no network) against the firmware process, free-running on
    its 100 Hz timer: the relayed "firmware" NC_HEARTBEAT comes at 10 Hz on average (gated on 0.1 s since the
    last one it came every 0.1x s, 9.5 Hz: the 100 Hz replies land just after each mark half the time), and
    its GS_CONTROL requests echo the firmware's current token (an arm, then a disarm: both pass the link's
    token check; the runtime refuses the arm for want of a state)."""
    import argparse
    import types

    from netcatch.groundstation import fc_link

    fc = fc_san()
    args = argparse.Namespace(lcm_url="memq://", params=None, can_interface="serial",
                              can_channel=f"socket://127.0.0.1:{fc.port}", connect_timeout_s=10.0, link_drop_s=0.1)
    usr2 = signal.getsignal(signal.SIGUSR2)
    link = fc_link.FcLinkProcess(args)
    beats: list = []
    link.lc.subscribe("NC_HEARTBEAT", lambda _, data: beats.append(link.nclcm.heartbeat_t.decode(data)))
    tokens = []
    try:
        end = time.monotonic() + 6.0
        link.send_control(0)  # a first valid frame: the firmware draws its first token there
        for seq, request in ((1, ARM), (2, DISARM)):
            while link.fc_status is None or int(link.fc_status["ARM_TOKEN"]) in (0, *tokens):
                assert time.monotonic() < end, f"no new token after {tokens}: {link.fc_status}"
                link.lc.handle_timeout(20)
            tokens.append(int(link.fc_status["ARM_TOKEN"]))
            link.on_supervisor(types.SimpleNamespace(request=request, request_seq=seq, state=0, episode=0))
        while time.monotonic() < end:
            link.lc.handle_timeout(100)
    finally:
        link.stop()
        link.stats()
        signal.signal(signal.SIGUSR2, usr2)
    rc, stats, _ = fc.stop()
    assert rc == 0
    assert (stats["rx"]["received"], stats["rx"]["bad_token"], stats["mode_name"]) == (3, 0, "disarmed")
    firmware = [b for b in beats if b.process == "firmware"]
    t = np.array([b.utime for b in firmware]) * 1e-6
    rate = (len(t) - 1) / (t[-1] - t[0])
    print(f"relayed firmware heartbeat: {len(t)} in {t[-1] - t[0]:.3f} s, {rate:.3f} Hz")
    assert len(t) >= 50 and abs(rate - 10.0) < 0.2


def test_disconnect_and_reconnect(db, period, reference_float, fc_san):
    """(e) The ground side goes away: the runtime keeps stepping and fails safe; a second ground station is
    turned away while one is connected; a new connection is served, counters start afresh, arm flies again."""
    states = random_states(np.random.default_rng(40), 10)
    fc, ground, _ = run_clean(fc_san, db, period, states, reference_float, "before disconnect")
    other = socket.create_connection(("127.0.0.1", fc.port), timeout=WAIT_S)
    assert other.recv(64) == b""  # closed at once: one ground station at a time
    other.close()
    last_heartbeat = ground.drain()[-1:] or [ground.last]
    counter, old_token = ground.counter, ground.token
    assert old_token != 0
    ground.close()
    time.sleep(0.3)
    ground = fc.connect(db)
    first = ground.next_pair()
    assert first.status["MODE"] in (MODE_FAILSAFE, MODE_MOTORS_OFF) and first.status["FAULTS"] & FAULT_STALE
    assert (first.status["HEARTBEAT"] - last_heartbeat[0].status["HEARTBEAT"]) % 256 > 1  # it kept stepping
    # A new connection: no token until its first valid frame, and then not the old connection's.
    assert first.status["ARM_TOKEN"] == 0
    ground.counter = counter - 1  # the old stream's last counter again: a new stream, not a repeat
    again = random_states(np.random.default_rng(41), 20)
    result = fly_armed(ground, db, again, period, reference_float, "after reconnect")
    assert result.slots[0].pair.status["ARM_TOKEN"] not in (0, old_token)
    ground.close()
    rc, stats, _ = fc.stop()
    assert rc == 0
    assert (stats["connections"], stats["connections_refused"], stats["disconnects"]) == (2, 1, 2)
    assert stats["rx"]["dropped"] == 0


def test_sigterm_writes_stats_atomically(db, fc_san, tmp_path):
    """(f) SIGTERM: exit 0, the statistics on stdout and in --stats-file (no temporary left behind)."""
    fc = fc_san()
    ground = fc.connect(db)
    ground.send_state(random_states(np.random.default_rng(50), 1)[0])
    ground.next_pair()
    ground.close()
    rc, stats, from_file = fc.stop()
    assert rc == 0 and stats == from_file
    for key in ("frames_received", "framing_errors", "rx", "steps", "steps_input", "steps_timer", "mode",
                "faults", "selftest_ok", "selftest_worst"):
        assert key in stats
    assert stats["rx"]["states_completed"] == 1 and stats["selftest_ok"] == 1 and stats["mode_name"] == "disarmed"
    assert not [p for p in os.listdir(tmp_path) if ".tmp." in p]


def test_int8_build_flies_the_int8_reference(db, params, period, fc_san):
    """The int8 build (plain -O2) on the same link: commands equal the integer kernel's numpy twin."""
    states = random_states(np.random.default_rng(60), 30)
    reference = Reference(params, "int8")
    fc, ground, _ = run_clean(lambda: fc_san(FIRMWARE / "int8" / "host" / "nc_fc_link"), db, period, states,
                              reference, "int8 (plain)")
    ground.close()
    rc, stats, _ = fc.stop()
    assert rc == 0 and stats["variant"] == "int8"


class QemuLink:
    """The Cortex-M4F link build under QEMU (session_launch.qemu_link_command): its UART is a TCP server, the boot
    self-test comes through semihosting on stdout."""

    def __init__(self, elf: Path) -> None:
        with socket.socket() as probe:  # a free port for QEMU to listen on
            probe.bind(("127.0.0.1", 0))
            self.port = probe.getsockname()[1]
        self.proc = subprocess.Popen(session_launch.qemu_link_command(elf, self.port),
                                     stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        self.lines: queue.Queue[str] = queue.Queue()
        threading.Thread(target=lambda: [self.lines.put(x) for x in self.proc.stdout], daemon=True).start()

    def connect(self, db) -> Ground:
        deadline = time.monotonic() + 30
        while True:
            try:
                return Ground(db, self.port)
            except (can.CanError, OSError, ValueError):
                if time.monotonic() > deadline or self.proc.poll() is not None:
                    raise
                time.sleep(0.05)

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()


@pytest.mark.skipif(shutil.which("qemu-system-arm") is None, reason="qemu-system-arm is not installed")
def test_m4f_under_qemu_answers_like_the_host_build(db, params, period, reference_float, fc_san):
    """The Cortex-M4F build (ports/m4f/link_main.c) under QEMU, the link on its UART: it arms, every state it
    is established to have stepped on gets the reference command, the same frame values as the host build's
    on the same states, and its own SysTick timer takes it to failsafe when the states stop. At least half the
    states must be stepped on as they came (39 of 40 on an idle 2-core host; a UART that dropped the bytes
    received before its set-up armed nothing); a stream short of that is repeated with a fresh QEMU."""
    states = random_states(np.random.default_rng(70), 40)
    expected = reference_float(db, states)
    best = 0
    for attempt in range(ATTEMPTS):
        qemu, ground = QemuLink(M4F), None
        try:
            ground = qemu.connect(db)
            boot = qemu.lines.get(timeout=60)
            assert re.search(r"selftest ok worst 0 variant float", boot), boot
            m4f = judge(stream(ground, states, period, arm_first=True), expected, period, bounded_transit=False)
            check_stream(m4f, "m4f")
            established = [s for s in m4f.slots if s.own]
            # When the states stop its own SysTick timer takes it to failsafe, however few states it kept up
            # with; one period less when the last state was not taken at all.
            after = ground.until(lambda p: p.status["MODE"] == MODE_FAILSAFE)
            stale = params.firmware.stale_input_periods
            low = stale if m4f.slots[-1].own else stale - 1
            assert low <= len(after) + 1 <= stale + 1, [p.status for p in after]
        finally:
            if ground is not None:
                ground.close()
            qemu.kill()
        best = max(best, len(established))
        if len(established) >= len(states) // 2:
            break
        print(f"m4f (QEMU): {len(established)} of {len(states)} states established (attempt {attempt + 1}): "
              f"{m4f.summary(period)}")
    else:
        raise AssertionError(f"QEMU did not keep the control period: at best {best} of {len(states)} states stepped "
                             f"on as they came in {ATTEMPTS} attempts")
    rtt = np.array([(s.pair.t - s.s5) * 1e3 for s in established])
    fc, hground, host = run_clean(lambda: fc_san(FIRMWARE / "float" / "host" / "nc_fc_link"), db, period, states,
                                  reference_float, "host (plain) for the M4F comparison")
    hground.close()
    fc.kill()
    keys = ("THRUST", "WX", "WY", "WZ", "MOTORS_ENABLED")
    compared = 0
    for k, (a, b) in enumerate(zip(m4f.slots, host.slots, strict=True)):
        if a.own and (b.own or b.on_time):
            assert [a.pair.command[x] for x in keys] == [b.pair.command[x] for x in keys], f"state {k}"
            compared += 1
    assert compared >= len(states) // 4
    print(f"m4f (QEMU): {len(established)} of {len(states)} states established, {compared} equal to the host "
          f"build's frames; state->command round trip median {np.median(rtt):.2f} ms, max {rtt.max():.2f} ms "
          f"(attempt {attempt + 1})")
