"""The ground station's state estimator (groundstation/estimator): the C++ filter core's unit tests, plain and
under ASan/UBSan (figure-eight tracking, body rates, coasting through a short dropout, invalid after the timeout,
rejected frames, malformed NC_MOCAP bytes, the innovation gate: declared and undeclared jumps, glitches, settling,
normal flight from a session's truth), the process's options, and the process live over real udpm multicast
inside a private network namespace: mocap frames in, estimates and heartbeats out, NC_EPISODE resets, clean exit
on SIGTERM."""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import statistics
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from netcatch.groundstation import messages

from .conftest import REPO

BUILD = REPO / "build" / "groundstation"
# A session's flying truth (groundstation/estimator/flight_truth.py): the gate's normal-flight test.
FLIGHT_TRUTH = REPO / "groundstation" / "estimator" / "flight_truth.bin"
SETTLE_FRAMES, REACQUIRE_FRAMES = 10, 5  # nc_estimator's defaults (kalman.hpp Config)
MAKE = ["make", "-s", "-j2", "-C", "groundstation/estimator", "OUT=../../build/groundstation",
        "LCM_CPP=../../build/lcm/cpp"]
# A private network namespace with multicast routed over loopback (groundstation.md section 2).
NAMESPACE_SETUP = "ip link set lo up && ip route add 224.0.0.0/4 dev lo"


@pytest.fixture(scope="module")
def build() -> Path:
    subprocess.run(["make", "-s", "lcm"], cwd=REPO, check=True, capture_output=True, timeout=300)
    out = subprocess.run(MAKE, cwd=REPO, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stdout + out.stderr
    return BUILD


def measured(stdout: str) -> dict[str, dict[str, str]]:
    """The 'measured NAME key=value ...' lines of the core test binary."""
    result: dict[str, dict[str, str]] = {}
    for line in stdout.splitlines():
        if line.startswith("measured "):
            name, *pairs = line.split()[1:]
            result[name] = dict(p.split("=", 1) for p in pairs if "=" in p)
    return result


@pytest.mark.parametrize("variant", ["nc_estimator_test_sanitize", "nc_estimator_test"])
def test_filter_core(build, variant):
    """Bounds (3-D RMS after 0.5 s of a 2 m x 1 m figure-eight, peak 5.8 m/s^2, 200 Hz, 0.5 mm noise): position
    < 1.5 mm and below the raw measurements' 0.87 mm, velocity < 0.1 m/s; a constant body rate within 1e-3 rad/s;
    the rest are exact counts and flags (see nc_estimator_test.cpp)."""
    env = dict(os.environ, ASAN_OPTIONS="detect_leaks=1:abort_on_error=0", UBSAN_OPTIONS="print_stacktrace=1")
    out = subprocess.run([str(build / variant), str(FLIGHT_TRUTH)], capture_output=True, text=True, timeout=120,
                         env=env)
    print(out.stdout)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "runtime error" not in out.stderr and "AddressSanitizer" not in out.stderr, out.stderr
    summary = re.search(r"(\d+) checks, (\d+) failures", out.stdout)
    assert summary is not None and int(summary.group(1)) > 1000 and summary.group(2) == "0"
    m = measured(out.stdout)
    assert float(m["figure_eight"]["position_rms_mm"]) < 1.5
    assert float(m["figure_eight"]["velocity_rms_m_s"]) < 0.1
    assert float(m["body_rate"]["max_error_rad_s"]) < 1e-3
    assert (m["coast_50ms"]["dropouts"], m["coast_50ms"]["frames_missed"]) == ("1", "9")
    assert float(m["coast_250ms"]["invalid_after_s"]) > 0.1 and m["coast_250ms"]["initialisations"] == "2"
    assert m["rejections"]["rejected"] == "9"
    # The gate (the binary checks the details): a declared 3.5 m jump gives no speed above the truth's (0 at the
    # spawn) + 0.5 m/s, valid or not, where the old filter published 225 m/s; an undeclared 2 m jump is re-acquired
    # after K gated frames; glitches change nothing; normal flight is not gated.
    for name in ("declared_reset", "declared_reset_stale_frame"):
        assert float(m[name]["max_speed_m_s"]) < 0.5
        assert int(m[name]["invalid_frames"]) == SETTLE_FRAMES - 1
    assert float(m["declared_reset_without_gate_or_reset"]["max_valid_speed_m_s"]) > 100
    assert (m["undeclared_jump"]["gated"], m["undeclared_jump"]["reacquisitions"]) == (str(REACQUIRE_FRAMES), "1")
    assert m["glitch_0.05m"]["identical_after"] == m["glitch_1m"]["identical_after"] == "1"
    flight = m["normal_flight"]
    assert int(flight["frames"]) > 4000 and int(flight["gated"]) <= int(flight["frames"]) // 1000
    assert flight["reacquisitions"] == "0"


def test_options(build):
    exe = str(build / "nc_estimator")
    out = subprocess.run([exe, "--help"], capture_output=True, text=True, timeout=10)
    assert out.returncode == 0
    for option in ("--lcm-url", "--body-id", "--rate-hz", "--coast-timeout-s", "--position-noise-m",
                   "--acceleration-noise-m-s2", "--rate-filter-s", "--gate-d2", "--timestamp-jitter-s",
                   "--settle-frames", "--reacquire-frames"):
        assert option in out.stdout
    for bad, words in ((["--rate-hz", "0"], "--rate-hz"), (["--coast-timeout-s", "nan"], "not a finite number"),
                       (["--position-noise-m=-1"], "outside"), (["--body-id", "1.5"], "not a 32-bit integer"),
                       (["--rate-filter-s"], "needs a value"), (["--frobnicate", "1"], "unknown option"),
                       (["--lcm-url", "nowhere"], "provider://"), (["--gate-d2", "0"], "outside"),
                       (["--settle-frames", "0"], "outside"), (["--reacquire-frames", "2.5"], "not a 32-bit integer"),
                       (["--timestamp-jitter-s", "-0.1"], "outside")):
        out = subprocess.run([exe, *bad], capture_output=True, text=True, timeout=10)
        assert out.returncode == 2 and words in out.stderr, (bad, out.stderr)


# What both live scripts share: the estimator started, a subscriber, a pump on an absolute schedule, frames.
LIVE_PRELUDE = textwrap.dedent("""
    import json, math, os, random, select, signal, struct, subprocess, sys, time
    import lcm
    from netcatch.groundstation import messages

    EXE, URL, RESULT = sys.argv[1], sys.argv[2], sys.argv[3]
    nclcm = messages.types()
    est = subprocess.Popen([EXE, "--lcm-url", URL], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    lc = lcm.LCM(URL)
    estimates, heartbeats = [], []
    lc.subscribe("NC_ESTIMATE", lambda ch, d: estimates.append((time.time(), nclcm.state_estimate_t.decode(d))))
    lc.subscribe("NC_HEARTBEAT", lambda ch, d: heartbeats.append((time.time(), nclcm.heartbeat_t.decode(d))))

    def pump(until):
        while True:
            left = until - time.time()
            if left <= 0:
                return
            if select.select([lc.fileno()], [], [], left)[0]:
                lc.handle()

    start = time.time()
    while not heartbeats and time.time() < start + 10:  # the estimator is up and subscribed
        pump(time.time() + 0.05)

    def frame(utime, seq, bodies):
        m = nclcm.mocap_frame_t()
        m.utime, m.seq, m.frame_number, m.latency_s = utime, seq, seq, 0.003
        m.num_bodies = len(bodies)
        m.body_id = [b[0] for b in bodies]
        m.position_m = [list(b[1]) for b in bodies]
        m.quaternion_wxyz = [list(b[2]) for b in bodies]
        m.tracking_valid = [b[3] for b in bodies]
        return m

    def truth(t):  # a circle of 0.5 m at 2 rad/s (1 m/s, 2 m/s^2), yawing at 1 rad/s
        p = [0.5 * math.cos(2 * t), 0.5 * math.sin(2 * t), 1.5 + 0.1 * t]
        v = [-math.sin(2 * t), math.cos(2 * t), 0.1]
        q = [math.cos(0.5 * t), 0.0, 0.0, math.sin(0.5 * t)]
        return p, v, q

    def d(m):
        return {k: (list(getattr(m, k)) if isinstance(getattr(m, k), (list, tuple)) else getattr(m, k))
                for k in m.__slots__}
""")

LIVE = LIVE_PRELUDE + textwrap.dedent("""
    # Malformed NC_MOCAP messages: random bytes, a truncated frame, another type's bytes, an absurd body count.
    good = frame(1, 0, [(1, (0, 0, 1), (1, 0, 0, 0), True)]).encode()
    hb = nclcm.heartbeat_t()
    hb.process = "test"
    bad_count = good[:40] + struct.pack(">i", 1 << 30) + good[44:]
    malformed = [os.urandom(97), good[:30], hb.encode(), bad_count]
    for data in malformed:
        lc.publish("NC_MOCAP", data)

    random.seed(1)
    t0 = int(time.time() * 1e6)
    frames, sent_at, accepted, rejected = 200, {}, [], 0
    seq = 0
    for k in range(frames):
        utime = t0 + 5000 * k
        pump(t0 / 1e6 + 0.005 * k)  # 200 Hz on an absolute schedule
        p, _, q = truth(0.005 * k)
        z = [x + random.gauss(0.0, 0.0005) for x in p]
        decoy = (2, (9.0, 9.0, 9.0), (1, 0, 0, 0), True)
        if k == 100:    # tracking lost
            m, ok = frame(utime, seq, [(1, z, q, False), decoy]), False
        elif k == 120:  # body 1 absent
            m, ok = frame(utime, seq, [decoy]), False
        elif k == 150:  # NaN position
            m, ok = frame(utime, seq, [(1, (z[0], float("nan"), z[2]), q, True), decoy]), False
        else:
            m, ok = frame(utime, seq, [decoy, (1, z, q, True)]), True
        seq += 1
        sent_at[utime] = time.time()
        lc.publish("NC_MOCAP", m.encode())
        if ok:
            accepted.append(utime)
        else:
            rejected += 1
        if k == 60:     # a repeated timestamp
            lc.publish("NC_MOCAP", m.encode())
            rejected += 1
    last = t0 + 5000 * (frames - 1)
    pump(time.time() + 0.6)  # frames stop: coasting, then invalid
    est.send_signal(signal.SIGTERM)
    out, err = est.communicate(timeout=20)
    pump(time.time() + 0.05)

    json.dump({"rc": est.returncode, "stdout": out, "stderr": err, "t0": t0, "last": last, "accepted": accepted,
               "rejected": rejected, "malformed": len(malformed), "frames_sent": frames + 1,
               "sent_at": {str(k): v for k, v in sent_at.items()},
               "estimates": [dict(d(m), received_at=at) for at, m in estimates],
               "heartbeats": [dict(d(m), received_at=at) for at, m in heartbeats]}, open(RESULT, "w"))
""")


def run_live(script_text: str, binary: Path, tmp_path: Path) -> tuple[dict, dict]:
    """Run a live script against the estimator inside a private namespace: its result and the exit counters."""
    script = tmp_path / "live.py"
    script.write_text(script_text)
    result = tmp_path / "result.json"
    command = f"{NAMESPACE_SETUP} && {sys.executable} {script} {binary} '{messages.SESSION_URL}' {result}"
    out = subprocess.run(["unshare", "-n", "sh", "-c", command], capture_output=True, text=True, timeout=120,
                         cwd=REPO)
    assert out.returncode == 0, out.stdout + out.stderr
    r = json.loads(result.read_text())
    assert r["rc"] == 0, r["stderr"]
    assert "runtime error" not in r["stderr"] and "Sanitizer" not in r["stderr"], r["stderr"]
    counters = json.loads(r["stdout"].strip().splitlines()[-1])
    print("counters:", counters)
    return r, counters


def truth(t: float) -> tuple[list[float], list[float]]:
    return [0.5 * math.cos(2 * t), 0.5 * math.sin(2 * t), 1.5 + 0.1 * t], [-math.sin(2 * t), math.cos(2 * t), 0.1]


@pytest.mark.skipif(shutil.which("unshare") is None or os.geteuid() != 0, reason="needs root and unshare")
@pytest.mark.parametrize("variant", ["nc_estimator", "nc_estimator_sanitize"])
def test_process_live_over_udpm(build, tmp_path, variant):
    """nc_estimator in a private namespace: 200 frames at 200 Hz (3 of them rejected, one repeated), 4 malformed
    messages; one estimate per accepted frame with the frame's utime, bounded tracking error (3-D RMS after 0.1 s:
    position < 2 mm, velocity < 0.15 m/s, body rate < 0.05 rad/s), coasting estimates once frames stop, invalid
    only after the 0.1 s timeout and from then on, the heartbeat's drop count, a clean exit with its counters.
    Run as built and under ASan/UBSan."""
    r, counters = run_live(LIVE, build / variant, tmp_path)
    t0, last = r["t0"], r["last"]

    # One estimate per accepted frame, published on receipt with the frame's utime; seq counts up without gaps.
    estimates = r["estimates"]
    seqs = [e["seq"] for e in estimates]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs))) and seqs[0] == 0
    on_frame = [e for e in estimates if e["utime"] == e["last_mocap_utime"]]
    assert [e["utime"] for e in on_frame] == r["accepted"]
    assert all(e["body_id"] == 1 for e in on_frame)
    # Invalid while the first initialisation settles (settle_frames frames, the initialising one included), then
    # valid throughout.
    settled = len(on_frame) - SETTLE_FRAMES + 1
    assert [e["valid"] for e in on_frame] == [False] * (SETTLE_FRAMES - 1) + [True] * settled
    assert all(e["settling"] for e in on_frame[:SETTLE_FRAMES - 1])

    # Tracking error against the truth (the decoy body 2 at (9, 9, 9) must not leak in).
    err_p, err_v, err_w = [], [], []
    for e in on_frame:
        t = (e["utime"] - t0) * 1e-6
        if t < 0.1:
            continue
        p, v = truth(t)
        err_p.append(sum((a - b) ** 2 for a, b in zip(e["position_m"], p, strict=True)))
        err_v.append(sum((a - b) ** 2 for a, b in zip(e["velocity_m_s"], v, strict=True)))
        err_w.append(sum((a - b) ** 2 for a, b in zip(e["body_rate_rad_s"], (0.0, 0.0, 1.0), strict=True)))
    rms_p, rms_v, rms_w = (math.sqrt(statistics.fmean(x)) for x in (err_p, err_v, err_w))
    latency_us = sorted((e["received_at"] - r["sent_at"][str(e["utime"])]) * 1e6 for e in on_frame)
    print(f"live tracking: position RMS {rms_p * 1e3:.3f} mm, velocity RMS {rms_v:.4f} m/s, body rate RMS "
          f"{rms_w:.2e} rad/s over {len(err_p)} frames; mocap publish -> estimate received: median "
          f"{statistics.median(latency_us):.0f} us, p99 {latency_us[int(0.99 * (len(latency_us) - 1))]:.0f} us")
    assert rms_p < 2e-3 and rms_v < 0.15 and rms_w < 0.05

    # Frames stop: predicted estimates stamped now, still from the last frame; valid while coasting, then invalid
    # (never before the 0.1 s timeout: utime - last >= the time the estimator itself waited) and it stays so.
    coast = [e for e in estimates if e["utime"] > last and e["last_mocap_utime"] == last]
    assert coast and all(e["utime"] != e["last_mocap_utime"] for e in coast)
    valid = [e["valid"] for e in coast]
    assert valid[0] and not valid[-1], valid
    first_invalid = valid.index(False)
    assert not any(valid[first_invalid:])
    # Anywhere in the run (the single-frame gaps at k = 100, 120, 150 included): invalid only past the timeout.
    assert all(e["utime"] - e["last_mocap_utime"] >= 100_000 for e in estimates if not e["valid"] and not e["settling"])
    assert counters["invalidations"] >= 1

    # Heartbeats: ok while tracking, invalid at the end, with the malformed and rejected messages counted.
    beats = r["heartbeats"]
    assert all(b["process"] == "estimator" and b["pid"] > 0 for b in beats)
    assert any(b["health"] == 0 and b["detail"] == "valid; gated 0, resets 0, reacquired 0" for b in beats)
    assert beats[-1]["health"] == 2 and beats[-1]["detail"].startswith("invalid: no mocap for")
    assert beats[-1]["messages_dropped"] == r["malformed"] + r["rejected"] == 4 + 4

    # The counters printed on SIGTERM.
    assert counters["malformed"] == r["malformed"]
    assert counters["frames"] == r["frames_sent"] and counters["rejected"] == r["rejected"]
    assert counters["accepted"] == len(r["accepted"])
    assert counters["dropouts"] == 3 and counters["frames_missed"] == 3
    assert counters["estimates_published"] >= len(estimates) > len(on_frame)


LIVE_JUMPS = LIVE_PRELUDE + textwrap.dedent("""
    random.seed(2)
    t0 = int(time.time() * 1e6)
    spawn = [2.0, -1.5, 1.0]              # where NC_EPISODE puts the vehicle: 2.5 m from the circle
    swapped = [2.0, 0.5, 1.0]             # 2 m from the spawn: an undeclared jump (a swapped rigid body)
    reset_k, glitch_k, jump_k, frames = 200, 300, 400, 600
    reset = nclcm.episode_reset_t()
    reset.episode, reset.pursuer_spawn, reset.evader_spawn = 0, spawn + [0.0], [0.0, 0.0, 1.0, 0.0]
    published, seq = {}, 0
    for k in range(frames):
        utime = t0 + 5000 * k
        pump(t0 / 1e6 + 0.005 * k)
        if k == reset_k:
            lc.publish("NC_EPISODE", os.urandom(40))   # malformed: counted, ignored
            published["reset_at"] = time.time()
            lc.publish("NC_EPISODE", reset.encode())
            p = truth(0.005 * k)[0]                    # the race of a live session: a frame captured before the
        elif k < reset_k:                              # jump arrives after the declaration
            p = truth(0.005 * k)[0]
        elif k < jump_k:
            p = spawn
        else:
            p = swapped
        if k == reset_k + 60:
            lc.publish("NC_EPISODE", reset.encode())   # the same episode again: moves nothing, ignored
        z = [x + random.gauss(0.0, 0.0005) for x in p]
        if k == glitch_k:
            z[1] += 0.3                                # one glitch frame
        lc.publish("NC_MOCAP", frame(utime, seq, [(1, z, (1, 0, 0, 0), True)]).encode())
        seq += 1
    pump(time.time() + 0.3)
    est.send_signal(signal.SIGTERM)
    out, err = est.communicate(timeout=20)
    pump(time.time() + 0.05)
    json.dump({"rc": est.returncode, "stdout": out, "stderr": err, "t0": t0, "spawn": spawn, "swapped": swapped,
               "reset_k": reset_k, "glitch_k": glitch_k, "jump_k": jump_k,
               "estimates": [dict(d(m), received_at=at) for at, m in estimates],
               "heartbeats": [dict(d(m), received_at=at) for at, m in heartbeats], **published}, open(RESULT, "w"))
""")


@pytest.mark.skipif(shutil.which("unshare") is None or os.geteuid() != 0, reason="needs root and unshare")
@pytest.mark.parametrize("variant", ["nc_estimator", "nc_estimator_sanitize"])
def test_process_jumps_live(build, tmp_path, variant):
    """Jumps through the process over udpm: the circle (<= 1.005 m/s), then NC_EPISODE with one frame from before
    the jump still arriving after it, 2.5 m to a spawn held still, a glitch frame, then an undeclared 2 m jump.
    No published estimate (valid or not) faster than the truth + 0.5 m/s; invalid at once on the reset and while
    settling (flagged), valid settle_frames frames after the jump frame; the glitch gated; the undeclared jump gated
    for K - 1 frames, re-acquired on the K-th, settled; counts in the estimates, the heartbeat and the exit JSON.
    Run as built and under ASan/UBSan."""
    r, counters = run_live(LIVE_JUMPS, build / variant, tmp_path)
    estimates, t0 = r["estimates"], r["t0"]

    def k_of(e: dict) -> int:  # the frame an on-frame estimate was corrected with
        return (e["utime"] - t0) // 5000

    speeds = [math.hypot(*e["velocity_m_s"]) for e in estimates]
    print(f"max published speed {max(speeds):.3f} m/s (valid: "
          f"{max(s for s, e in zip(speeds, estimates, strict=True) if e['valid']):.3f}), truth <= 1.005 m/s")
    assert max(speeds) < 1.005 + 0.5

    on_frame = [e for e in estimates if e["utime"] == e["last_mocap_utime"]]
    by_k = {k_of(e): e for e in on_frame}
    reset_k, glitch_k, jump_k = r["reset_k"], r["glitch_k"], r["jump_k"]
    # The reset: an invalid estimate at once (before the next frame's), then the stale frame and the jump frame both
    # (re)initialise the settling; valid from the settle_frames-th frame at the spawn.
    # (Not an estimate that was in flight when the reset went out: one corrected with an earlier frame, or one
    # coasting that was stamped before it; a stall of the receiving side delivers those after reset_at.)
    def in_flight(e: dict) -> bool:
        on = e["utime"] == e["last_mocap_utime"]
        return k_of(e) < reset_k if on else e["utime"] < r["reset_at"] * 1e6

    after_reset = [e for e in estimates if e["received_at"] >= r["reset_at"] and not in_flight(e)]
    assert not after_reset[0]["valid"] and after_reset[0]["utime"] != after_reset[0]["last_mocap_utime"]
    settle_end = reset_k + SETTLE_FRAMES  # the stale frame at reset_k, then SETTLE_FRAMES frames from reset_k + 1
    assert all(not by_k[k]["valid"] and by_k[k]["settling"] for k in range(reset_k, settle_end))
    assert by_k[settle_end]["valid"] and not by_k[settle_end]["settling"]
    assert all(not e["valid"] for e in estimates if reset_k <= (e["last_mocap_utime"] - t0) // 5000 < settle_end)
    assert math.dist(by_k[glitch_k - 1]["position_m"], r["spawn"]) < 2e-3
    # The glitch: no estimate from it, the state unaffected.
    assert glitch_k not in by_k and math.dist(by_k[glitch_k + 1]["position_m"], r["spawn"]) < 2e-3
    # The undeclared jump: K - 1 gated frames (coasting estimates, valid, at the spawn), the K-th re-acquires.
    assert all(k not in by_k for k in range(jump_k, jump_k + REACQUIRE_FRAMES - 1))
    coasting = [e for e in estimates if e["last_mocap_utime"] == t0 + 5000 * (jump_k - 1) and
                e["utime"] != e["last_mocap_utime"]]
    assert coasting and all(e["valid"] and math.dist(e["position_m"], r["spawn"]) < 0.01 for e in coasting)
    reacquired_k = jump_k + REACQUIRE_FRAMES - 1
    assert not by_k[reacquired_k]["valid"] and by_k[reacquired_k]["settling"]
    valid_again = reacquired_k + SETTLE_FRAMES - 1
    assert all(not by_k[k]["valid"] for k in range(reacquired_k, valid_again))
    assert by_k[valid_again]["valid"] and math.dist(by_k[valid_again]["position_m"], r["swapped"]) < 2e-3
    last = on_frame[-1]
    assert (last["gated_frames"], last["resets"], last["reacquisitions"]) == (1 + REACQUIRE_FRAMES, 1, 1)
    assert last["valid"] and 0 <= last["innovation_d2"] < 200

    beats = r["heartbeats"]
    assert beats[-1]["detail"].endswith(f"gated {1 + REACQUIRE_FRAMES}, resets 1, reacquired 1")
    for key, value in (("gated", 1 + REACQUIRE_FRAMES), ("resets", 1), ("reacquisitions", 1),
                       ("settle_restarts", 1), ("settled", 3), ("episode_messages", 2), ("episode_repeated", 1),
                       ("malformed_episode", 1), ("malformed", 1), ("initialisations", 2), ("rejected", 0)):
        assert counters[key] == value, (key, counters)
    assert counters["fused_d2_max"] < 200  # the gate
