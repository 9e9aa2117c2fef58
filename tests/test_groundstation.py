"""The ground station end to end: one headless session (`netcatch gs run`) over real udpm multicast inside a
private network namespace, with an independent C++ subscriber decoding the live traffic and a Python
publisher injecting malformed messages on every channel; then the session folder is checked (log, summary,
report, PNGs) and `netcatch gs analyse` is run on the log and on a truncated copy of it.
Unit parts: the vehicle stepping API, the task judgement, the fc_link frame building, the spawn file."""

from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from netcatch import params as params_mod
from netcatch.groundstation import analyse, fc_link, messages, session_launch, supervisor
from netcatch.groundstation.can import frames
from netcatch.sim_c import bindings

from . import realtime

REPO = Path(__file__).resolve().parents[1]
NAMESPACE = shutil.which("unshare") is not None and os.geteuid() == 0

SUBSCRIBER_CPP = r"""
#include <lcm/lcm-cpp.hpp>
#include <unistd.h>
#include <chrono>
#include <cstdio>
#include <map>
#include <string>
#include "nclcm/mocap_frame_t.hpp"
#include "nclcm/state_estimate_t.hpp"
#include "nclcm/evader_state_t.hpp"
#include "nclcm/policy_io_t.hpp"
#include "nclcm/vehicle_truth_t.hpp"
#include "nclcm/heartbeat_t.hpp"
#include "nclcm/supervisor_state_t.hpp"
#include "nclcm/supervisor_event_t.hpp"
#include "nclcm/episode_reset_t.hpp"
#include "nclcm/host_stall_t.hpp"
#include "nclcm/rc_frame_t.hpp"

// Counts the messages of every channel that decode with the C++ bindings (and those that do not), until the file
// argv[3] exists (the session has ended) or argv[2] seconds have passed.
struct Counter {
    std::map<std::string, long> ok, bad;
    template <class T> void handle(const lcm::ReceiveBuffer *rbuf, const std::string &channel) {
        T msg;
        if (msg.decode(rbuf->data, 0, rbuf->data_size) == (int)rbuf->data_size) ok[channel]++; else bad[channel]++;
    }
};

int main(int argc, char **argv) {
    if (argc != 4) return 2;
    lcm::LCM lc(argv[1]);
    double seconds = atof(argv[2]);
    Counter c;
#define SUB(CH, T) lc.subscribeFunction(CH, +[](const lcm::ReceiveBuffer *b, const std::string &ch, Counter *k) { \
        k->handle<nclcm::T>(b, ch); }, &c)
    SUB("NC_MOCAP", mocap_frame_t);
    SUB("NC_ESTIMATE", state_estimate_t);
    SUB("NC_EVADER", evader_state_t);
    SUB("NC_POLICY_IO", policy_io_t);
    SUB("NC_VEHICLE_TRUTH", vehicle_truth_t);
    SUB("NC_HEARTBEAT", heartbeat_t);
    SUB("NC_SUPERVISOR_STATE", supervisor_state_t);
    SUB("NC_SUPERVISOR_EVENT", supervisor_event_t);
    SUB("NC_EPISODE", episode_reset_t);
    SUB("NC_HOST_STALL", host_stall_t);
    SUB("NC_RC_FRAME", rc_frame_t);
    auto end = std::chrono::steady_clock::now() + std::chrono::duration<double>(seconds);
    while (std::chrono::steady_clock::now() < end && access(argv[3], F_OK) != 0) lc.handleTimeout(50);
    printf("{");
    const char *sep = "";
    for (auto &kv : c.ok) {
        printf("%s\"%s\": [%ld, %ld]", sep, kv.first.c_str(), kv.second, c.bad[kv.first]);
        sep = ", ";
    }
    printf("}\n");
    return 0;
}
"""

# Malformed input into the running session: random bytes, a truncated message and a wrong fingerprint on every
# channel, a few times a second. The processes must count and drop them and carry on.
# Publishes until the session has ended (the file argv[3] exists; 10 min at most): a fixed duration ran out
# before the processes had started when a clean checkout's first session took longer to set up.
GARBAGE_PY = textwrap.dedent("""
    import os, sys, time, random, lcm
    sys.path.insert(0, sys.argv[2])
    from netcatch.groundstation import messages
    lc = lcm.LCM(sys.argv[1])
    rng = random.Random(1)
    good = messages.types().heartbeat_t().encode()
    end = time.time() + 600
    sent = 0
    while time.time() < end and not os.path.exists(sys.argv[3]):
        for ch in messages.CHANNELS:
            bad = [bytes(rng.getrandbits(8) for _ in range(rng.randint(1, 64))), good[: len(good) // 2],
                   b"\\x00" * 8 + good[8:]]
            lc.publish(ch, rng.choice(bad))
            sent += 1
        time.sleep(0.25)
    print(sent)
""")


@pytest.fixture(scope="module")
def built():
    subprocess.run(["make", "-s", "lcm", "sim_c", "firmware", "groundstation"], cwd=REPO, check=True,
                   capture_output=True, timeout=1800)
    return True


@pytest.fixture(scope="module")
def subscriber(built, tmp_path_factory):
    import lcm as lcm_pkg

    site = Path(lcm_pkg.__file__).resolve().parents[1]
    src = tmp_path_factory.mktemp("sub") / "subscriber.cpp"
    src.write_text(SUBSCRIBER_CPP)
    exe = src.with_suffix("")
    out = subprocess.run(["g++", "-std=c++17", "-O1", "-Wall", "-Wextra", "-Werror", f"-I{REPO}/build/lcm/cpp",
                          f"-I{site}/include", str(src), f"-L{site}/lib", "-llcm", f"-Wl,-rpath,{site}/lib", "-o",
                          str(exe)], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    return exe


@pytest.fixture(scope="module")
def session(built, subscriber, tmp_path_factory):
    """One episode of the shipped pursuer (float firmware, host) against Hover, run with --host-network inside a
    namespace this test makes, so that the C++ subscriber and the garbage publisher share its multicast. Flown again
    (up to realtime.ATTEMPTS) when a stall of the machine aborted it (tests/realtime.py)."""
    if not NAMESPACE:
        pytest.skip("needs root and unshare for the private network namespace")
    for attempt in range(realtime.ATTEMPTS):
        out = tmp_path_factory.mktemp("gs") / "session"
        garbage = out.parent / "garbage.py"
        garbage.write_text(GARBAGE_PY)
        url = messages.SESSION_URL
        py = sys.executable
        gs = (f"{py} -m netcatch.cli gs run --host-network --episodes 1 --evader hover --out {out} "
              f"--realtime-priority 0")
        script = (f"ip link set lo up && ip route add 224.0.0.0/4 dev lo && "
                  f"{{ {subscriber} '{url}' 600 {out}.ended > {out}.sub.json & }} && "
                  f"{{ {py} {garbage} '{url}' {REPO} {out}.ended > {out}.garbage.txt & }} && {gs}; rc=$?; "
                  f"touch {out}.ended; wait; exit $rc")
        result = subprocess.run(["unshare", "-n", "sh", "-c", script], cwd=REPO, capture_output=True, text=True,
                                timeout=600)
        print(result.stdout[-3000:])
        stalled = (out / "summary.json").exists() and realtime.machine_aborts(
            json.loads((out / "summary.json").read_text()))
        if not stalled:
            break
        print(f"session attempt {attempt + 1}: the machine stalled before the abort {stalled}: flying it again")
    return out, result


def test_session_finishes_with_a_recorded_outcome(session):
    out, result = session
    summary = json.loads((out / "summary.json").read_text())
    assert len(summary["episodes"]) == 1
    episode = summary["episodes"][0]
    if realtime.machine_aborts(summary):
        pytest.skip(f"in each of {realtime.ATTEMPTS} attempts a stall of the machine aborted the episode: {episode}")
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    assert episode["outcome"] in analyse.OUTCOMES and episode["outcome"] != "aborted", episode
    assert 0.0 < episode["time_s"] <= params_mod.load().task.episode_s + 0.05
    processes = summary["processes"]
    assert processes["failure"] == ""
    assert {name: pr["exit_code"] for name, pr in processes["processes"].items()} == \
        {name: 0 for name in processes["processes"]}
    print("session:", analyse.console_summary(summary))


def test_log_holds_every_channel_at_its_rate(session):
    out, _ = session
    summary = json.loads((out / "summary.json").read_text())
    channels = summary["channels"]
    for channel in set(messages.CHANNELS) - messages.ON_OCCASION - messages.ONLY_WITH_BETAFLIGHT:
        assert channels[channel]["messages"] > 0, channel
    for channel, hz in analyse.EXPECTED_HZ.items():
        rate = channels[channel]["rate_hz"]
        assert 0.9 * hz < rate < 1.1 * hz, (channel, rate)
    beats = channels["NC_HEARTBEAT"]["per_process"]
    assert set(supervisor.REQUIRED) <= set(beats), beats
    # LCM drops rather than queues; on loopback it should not while an episode flies. (Before the first one, as
    # the Python processes import at ordinary priority here, a publisher can be held long enough to skip ticks:
    # one CI run had a 50 ms hole in every 200 Hz channel in the first second, 1.1 % of a one-episode session.)
    by_channel, _, _ = analyse.read_log(out / "session.lcmlog")
    run_utime = min(e.utime for _, e in by_channel["NC_SUPERVISOR_EVENT"] if e.kind == "run")
    total = lost = 0
    for channel in analyse.EXPECTED_HZ:
        seqs = [m.seq for t, m in by_channel[channel] if t >= run_utime]
        total, lost = total + len(seqs), lost + analyse.seq_lost(seqs)
    print(f"while the episode flew: {lost} of {total + lost} messages lost; over the session: "
          f"{sum(c['lost'] for c in channels.values())}")
    assert total > 100 and lost <= 0.01 * total, channels
    timing = summary["timing"]
    assert timing["mocap_to_command_ms"]["n"] > 50 and timing["loop_period_ms"]["n"] > 50
    # Commands come back for the states sent: the round trip is a fraction of a control period, not a period.
    assert timing["parts_ms"]["can_round_trip_with_firmware"]["median"] < 5.0


def test_independent_subscriber_decodes_live_traffic(session):
    out, _ = session
    counts = json.loads(Path(f"{out}.sub.json").read_text())
    for channel in set(messages.CHANNELS) - messages.ON_OCCASION - messages.ONLY_WITH_BETAFLIGHT:
        assert counts[channel][0] > 0, (channel, counts)
    assert counts["NC_VEHICLE_TRUTH"][0] > 200
    # the garbage publisher's messages are the ones the C++ decoders refuse
    assert sum(bad for _, bad in counts.values()) > 0


def test_processes_count_malformed_messages_and_survive(session):
    out, result = session
    sent = int(Path(f"{out}.garbage.txt").read_text())
    assert sent > 50
    summary = json.loads((out / "summary.json").read_text())
    stats = {name: pr["final_stats"] for name, pr in summary["processes"]["processes"].items()}
    for name in ("vehicle", "mocap", "evader", "fc_link", "supervisor"):
        assert stats[name]["messages_dropped"] > 0, (name, stats[name])
    assert stats["estimator"]["malformed"] > 0
    assert result.returncode == 0


def test_pictures_exist_and_are_not_blank(session):
    from PIL import Image

    out, _ = session
    pngs = sorted(out.glob("episode_000*.png"))
    assert {p.name for p in pngs} >= {"episode_000_perspective.png", "episode_000_top.png", "episode_000_side.png"}
    for png in pngs:
        pixels = np.asarray(Image.open(png).convert("RGB")).reshape(-1, 3)
        colours = np.unique(pixels, axis=0)
        assert len(colours) > 20, (png, len(colours))
    report = (out / "report.md").read_text()
    assert "episode_000" in report and "Latency" in report


def test_analyse_reproduces_the_summary_and_survives_a_truncated_log(session, tmp_path):
    out, _ = session
    log = out / "session.lcmlog"
    again = subprocess.run([sys.executable, "-m", "netcatch.cli", "gs", "analyse", str(log), "--out",
                            str(tmp_path / "again"), "--no-render"], capture_output=True, text=True, timeout=300)
    assert again.returncode == 0, again.stderr
    first = json.loads((out / "summary.json").read_text())
    second = json.loads((tmp_path / "again" / "summary.json").read_text())
    assert second["episodes"] == first["episodes"] and second["timing"] == first["timing"]
    rmse = second["rmse"]
    # The nominal airframe against the nominal model: only float32 prediction noise. Samples are the 200 Hz ticks
    # whose command holds for 10 ms, about 95 per second of flight (a catch of Hover takes about a second).
    flight_s = sum(e["time_s"] for e in first["episodes"])
    assert rmse["samples"] > 40 * flight_s and rmse["position_xy_m"] < 1e-4, (rmse, flight_s)
    # A whole log (the session's events rewritten: lcm-logger may tear its very last event when stopped) has no
    # note; the same log cut inside an event is analysed up to the cut and says so.
    import lcm

    whole = tmp_path / "whole.lcmlog"
    reader, writer = lcm.EventLog(str(log), "r"), lcm.EventLog(str(whole), "w", overwrite=True)
    ends, end = [], 0
    while (event := reader.read_next_event()) is not None:
        writer.write_event(event.timestamp, event.channel, event.data)
        end += analyse.EVENT_HEADER_BYTES + len(event.channel.encode()) + len(event.data)
        ends.append(end)
    writer.close()
    clean = subprocess.run([sys.executable, "-m", "netcatch.cli", "gs", "analyse", str(whole), "--no-render",
                            "--out", str(tmp_path / "whole")], capture_output=True, text=True, timeout=300)
    assert clean.returncode == 0, clean.stderr
    assert json.loads((tmp_path / "whole" / "summary.json").read_text())["note"] == ""
    data = whole.read_bytes()
    cut = tmp_path / "cut.lcmlog"
    assert ends[-1] == len(data)
    cut.write_bytes(data[: ends[len(ends) * 2 // 3] + 5])  # 5 bytes into the event after two thirds of them
    partial = subprocess.run([sys.executable, "-m", "netcatch.cli", "gs", "analyse", str(cut), "--no-render"],
                             capture_output=True, text=True, timeout=300)
    assert partial.returncode == 0, partial.stderr
    cut_summary = json.loads((tmp_path / "summary.json").read_text())
    assert "truncated" in cut_summary["note"]
    assert cut_summary["channels"]["NC_VEHICLE_TRUTH"]["messages"] < first["channels"]["NC_VEHICLE_TRUTH"]["messages"]
    missing = subprocess.run([sys.executable, "-m", "netcatch.cli", "gs", "analyse", str(tmp_path / "none.lcmlog")],
                             capture_output=True, text=True, timeout=120)
    assert missing.returncode == 1 and "no such log" in missing.stderr


# ---- unit parts (no namespace) ----

def test_vehicle_steps_continue_the_delay_line():
    """Stepping a Vehicle 10 ms at a time equals one rollout of the same commands (same model, same delay line)."""
    rng = np.random.default_rng(3)
    p = params_mod.load()
    commands = np.column_stack([p.sim.gravity_m_s2 + rng.normal(0, 2, 50), rng.normal(0, 1, (50, 3))])
    vehicle = bindings.Vehicle([0.5, -1.0, 2.0, 0.3])
    init = vehicle.state.copy()
    stepped = []
    for c in commands:
        assert vehicle.step(c, 10) == 0
        stepped.append(vehicle.state.copy())
    rolled, status = bindings.rollout(init, commands)
    assert status == 0
    np.testing.assert_array_equal(np.asarray(stepped), rolled[1:])


def test_randomised_airframe_comes_from_the_plant_builder_with_its_motor_lag_decay():
    """--randomise-airframe: a plant of netcatch.params.plant_values (the training randomisation's builder), its
    motor-lag decay carried into C beside its time constant, in both builds."""
    from netcatch.groundstation import vehicle

    p = params_mod.load()
    plant = vehicle.randomised_plant(p, 3)
    assert plant["motor_time_constant"] != p.motor.time_constant_s
    assert plant["motor_lag_decay"] == math.exp(-p.sim.dt_inner_s / plant["motor_time_constant"])
    np.testing.assert_array_equal(bindings.plant_values(plant)[5:7],
                                  [plant["motor_time_constant"], plant["motor_lag_decay"]])
    for float32 in (False, True):
        airframe = bindings.Vehicle([0.0, 0.0, 2.0, 0.0], plant=plant, float32=float32)
        assert airframe.step([p.sim.gravity_m_s2, 0.0, 0.0, 0.0], 10) == 0


def test_judge_finds_a_catch_and_a_crash():
    p = params_mod.load()
    pursuer = bindings.Vehicle([0.0, 0.0, 2.0, 0.0]).state.copy()
    radius = p.arena("small").net_radius_m
    evader_before = pursuer.copy()
    evader_before[0:3] = [radius + 0.5, 0.0, 2.0]   # ahead of the net
    evader_after = evader_before.copy()
    evader_after[0] = radius - 0.5                   # passed through it
    reason, _ = bindings.judge(False, np.stack([pursuer, evader_before]), np.stack([pursuer, evader_after]))
    assert supervisor.DONE_REASONS[reason] == "catch"
    crashed = pursuer.copy()
    crashed[2] = 0.01
    reason, _ = bindings.judge(False, np.stack([pursuer, evader_before]), np.stack([crashed, evader_before]))
    assert supervisor.DONE_REASONS[reason] == "pursuer_crash"
    reason, _ = bindings.judge(False, np.stack([pursuer, evader_before]), np.stack([pursuer, evader_before]))
    assert reason == 0


def test_state_frames_decode_to_the_quantised_state():
    class Msg:
        pass

    est, ev = Msg(), Msg()
    q = np.array([-0.7, 0.1, -0.5, 0.5])
    est.position_m, est.velocity_m_s, est.quaternion_wxyz = [1.2345, -2.5, 3.0], [0.5, -0.25, 40.0], \
        list(q / np.linalg.norm(q))
    ev.position_m, ev.velocity_m_s = [-1.0, 2.0, 1.5], [0.0, 1.0, -1.0]
    db = frames.database()
    payloads = [(db.get_message_by_name(name).frame_id, frames.encode(db, name, values, 0))
                for name, values in fc_link.state_frames(est, ev)]
    state = np.asarray(fc_link.decoded_state(db, payloads))
    np.testing.assert_allclose(state[0:3], est.position_m, atol=0.0005)
    assert state[5] == pytest.approx(32.767)  # out of the signal's range: clipped, not wrapped
    qn = -np.asarray(est.quaternion_wxyz)  # sent with w >= 0
    np.testing.assert_allclose(state[6:10], qn, atol=1e-4)
    np.testing.assert_allclose(state[10:16], [*ev.position_m, *ev.velocity_m_s], atol=0.0005)


def test_session_progress_line_counts_episode_outcomes_over_memq():
    """The launcher's progress line: which episode of how many, and how the ended ones ended (from
    NC_SUPERVISOR_EVENT; non-outcome events and malformed messages do not count)."""
    messages.types()
    watch = session_launch.SessionWatch("memq://")
    assert watch.progress() == ""
    state = messages.message_type("NC_SUPERVISOR_STATE")()
    state.episode, state.episodes_total, state.episode_time_s = -1, 50, 0.0
    watch.lc.publish("NC_SUPERVISOR_STATE", state.encode())
    watch.lc.handle_timeout(100)
    assert watch.progress() == ", starting"
    for seq, kind in enumerate(("arm", "catch", "timeout", "catch", "watchdog", "pursuer_crash")):
        event = messages.message_type("NC_SUPERVISOR_EVENT")()
        event.seq, event.kind = seq, kind
        watch.lc.publish("NC_SUPERVISOR_EVENT", event.encode())
        watch.lc.handle_timeout(100)
    watch.lc.publish("NC_SUPERVISOR_EVENT", b"\x00garbage")
    watch.lc.handle_timeout(100)
    state.episode, state.episode_time_s = 4, 3.45
    watch.lc.publish("NC_SUPERVISOR_STATE", state.encode())
    watch.lc.handle_timeout(100)
    assert watch.progress() == ", episode 5/50 (3.5 s), 2 catch, 1 pursuer_crash, 1 timeout"


def test_a_failsafe_while_held_at_the_spawn_does_not_leave_the_next_flight_in_land_mode(built):
    """The vehicle process over memq: a flight computer that failed safe while the episode was arming (the airframe
    held at its spawn) and was armed again flies the episode on its commands; a failsafe in the air latches land
    mode until the next episode, and the airframe then descends on the land law, not on the last command."""
    import argparse

    from netcatch.groundstation import vehicle
    from netcatch.groundstation.supervisor_states import ARMING, FC_ACTIVE, FC_FAILSAFE_LAND, RUNNING

    proc = vehicle.VehicleProcess(argparse.Namespace(lcm_url="memq://", params=None, randomise_airframe=None,
                                                     airframe="nominal", fc="model", wait_for=None))
    episode = messages.message_type("NC_EPISODE")()
    episode.episode, episode.pursuer_spawn = 0, [0.0, 0.0, 2.0, 0.0]
    proc.on_episode(episode)
    state = messages.message_type("NC_SUPERVISOR_STATE")()
    state.episode, state.state = 0, ARMING
    proc.on_supervisor(state)

    def command(mode: int, thrust: float) -> None:
        io = messages.message_type("NC_POLICY_IO")()
        io.mode, io.motors_enabled, io.command = mode, True, [thrust, 0.0, 0.0, 0.0]
        proc.on_command(io)

    g = params_mod.load().sim.gravity_m_s2
    command(FC_FAILSAFE_LAND, 0.0)  # failed safe on the ground: not latched
    state.state = RUNNING
    proc.on_supervisor(state)
    assert not proc.pinned and proc.board_mode == vehicle.BOARD_RATE
    command(FC_ACTIVE, 1.5 * g)
    for _ in range(30):
        proc.tick_due_s = time.monotonic()
        proc.tick(0.0)
    climbed = proc.vehicle.state[2]
    assert climbed > 2.01  # flown on the command: 1.5 g up
    command(FC_FAILSAFE_LAND, 1.5 * g)  # failed safe in the air: latched, whatever is commanded after it
    command(FC_ACTIVE, 1.5 * g)
    assert proc.board_mode == vehicle.BOARD_LAND
    vz = proc.vehicle.state[5]
    for _ in range(100):
        proc.tick_due_s = time.monotonic()
        proc.tick(0.0)
    assert proc.vehicle.state[5] < vz  # the land law brakes the climb instead of following 1.5 g up


def test_the_session_knows_every_outcome_of_the_task():
    from netcatch import contracts

    assert set(contracts.DONE_REASONS[1:]) <= set(analyse.OUTCOMES)


def test_bad_spawn_file_is_a_clear_error(tmp_path):
    bad = tmp_path / "spawns.json"
    bad.write_text("[[1, 2, 3]]")
    with pytest.raises(ValueError, match="spawn file"):
        supervisor.load_spawns(bad, 1)
    bad.write_text("not json")
    with pytest.raises(ValueError, match="spawn file"):
        supervisor.load_spawns(bad, 1)


def test_replay_is_deterministic_and_tells_policies_apart(session, tmp_path):
    """The session's recorded firmware inputs through the same export again: every command identical (as the
    CAN frame carries it); through the int8 export of the same checkpoint: the steps that differ are listed."""
    out, _ = session
    log = out / "session.lcmlog"
    same = subprocess.run([sys.executable, "-m", "netcatch.cli", "gs", "replay", str(log), "--json",
                           str(tmp_path / "same.json")], capture_output=True, text=True, timeout=300)
    assert same.returncode == 0, same.stderr
    result = json.loads((tmp_path / "same.json").read_text())
    assert result["steps"] > 50 and result["differing_steps"] == 0, result["differences"][:3]
    other = subprocess.run([sys.executable, "-m", "netcatch.cli", "gs", "replay", str(log), "--pursuer",
                            str(REPO / "build" / "export" / "int8"), "--json", str(tmp_path / "other.json")],
                           capture_output=True, text=True, timeout=300)
    assert other.returncode == 0, other.stderr
    result = json.loads((tmp_path / "other.json").read_text())
    assert result["differing_steps"] > 0
    assert all(d["recorded_raw"] != d["replayed_raw"] for d in result["differences"])


def test_bad_inputs_at_the_edges_are_named_and_leave_nothing(tmp_path):
    """A pursuer export of the wrong role, a parameter file with a bad value, an unknown fault: each a clear
    error naming it, exit 1, no session folder."""
    evader_export = REPO / "build" / "export" / "evader_float"
    bad_params = tmp_path / "bad.toml"
    bad_params.write_text((REPO / "params.toml").read_text().replace("mocap_rate_hz = 200.0", "mocap_rate_hz = -5.0"))
    cases = [(["--pursuer", str(evader_export)], "exports the evader"),
             (["--params", str(bad_params)], "groundstation.mocap_rate_hz"),
             (["--inject", "bogus@1"], "--inject"),
             (["--evader", str(tmp_path)], "not an export folder"),
             (["--arena", "large", "--pursuer", str(REPO / "build" / "export" / "float")],
              "exports the pursuer of the small arena, not the pursuer of large")]
    for extra, message in cases:
        out = tmp_path / "session"
        result = subprocess.run([sys.executable, "-m", "netcatch.cli", "gs", "run", "--out", str(out), *extra],
                                capture_output=True, text=True, timeout=600, cwd=REPO)
        assert result.returncode == 1, (extra, result.stderr)
        assert message in result.stderr, (extra, result.stderr)
        assert not out.exists(), extra


def gs_run(out: Path, *args: str) -> dict:
    """`netcatch gs run ARGS` against Hover into `out`: its summary, with the exit code, the folder and the output
    under "test"."""
    result = subprocess.run([sys.executable, "-m", "netcatch.cli", "gs", "run", *args, "--evader", "hover",
                             "--no-render", "--out", str(out)], cwd=REPO, capture_output=True, text=True, timeout=600)
    output = result.stdout[-3000:] + result.stderr[-3000:]
    assert (out / "summary.json").exists(), output
    summary = json.loads((out / "summary.json").read_text())
    return {**summary, "test": {"code": result.returncode, "out": out, "output": output}}


@pytest.mark.skipif(not NAMESPACE, reason="needs root and unshare")
def test_large_arena_session_flies_the_large_shipped_policies(built, tmp_path):
    """`--arena large` builds and flies policies/large.ckpt (its exports, its own firmware build), not the small
    arena's policy in a large arena: the firmware reports the large export's fingerprint."""
    out = tmp_path / "large"
    result = subprocess.run([sys.executable, "-m", "netcatch.cli", "gs", "run", "--arena", "large", "--episodes", "1",
                             "--no-render", "--out", str(out)], cwd=REPO, capture_output=True, text=True, timeout=900)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["episodes"][0]["outcome"] in analyse.OUTCOMES
    exports = {name: json.loads((REPO / "build" / "export" / name / "model.json").read_text())
               for name in ("large_float", "large_evader_float", "float")}
    assert {exports[n]["source"]["arena"] for n in ("large_float", "large_evader_float")} == {"large"}
    fingerprint = summary["processes"]["processes"]["firmware"]["final_stats"]["fingerprint"]
    assert fingerprint == exports["large_float"]["fingerprint"] != exports["float"]["fingerprint"]
    by_channel, _, _ = analyse.read_log(out / "session.lcmlog")
    assert {msg.policy for _, msg in by_channel["NC_EVADER"]} == {exports["large_evader_float"]["fingerprint"]}


@pytest.mark.skipif(not NAMESPACE or shutil.which("qemu-system-arm") is None,
                    reason="needs root, unshare and qemu-system-arm")
def test_qemu_target_flies_an_episode(built, tmp_path):
    """`--target qemu`: the Cortex-M4F build of the link firmware under qemu-system-arm (its UART carried to TCP)
    is the flight computer of a whole episode: it boots, arms through the token, flies on states it is sent, and
    when QEMU cannot keep the 100 Hz period (on 2 cores the session's own processes take about 1.4 of them and
    QEMU most of the rest, docs/reliability.md) its failsafe lands the vehicle safely."""
    def fly(attempt: int) -> dict:
        return gs_run(tmp_path / f"qemu-{attempt + 1}", "--target", "qemu", "--episodes", "1")

    def check(summary: dict) -> None:
        out = summary["test"]["out"]
        assert summary["processes"]["processes"]["firmware"]["exit_code"] == 0
        assert "m4f" in (out / "processes" / "firmware.log").read_text()  # the M4F build's boot line (semihosting)
        assert summary["channels"]["NC_POLICY_IO"]["messages"] > 100
        print("qemu session:", analyse.console_summary(summary), summary["landings"])
        if "outcome" not in summary["episodes"][0]:  # never armed: QEMU kept no state fresh for the arm to take
            assert any(e["kind"] == "arm_failed" for e in summary["events"]), summary["events"]
            assert summary["test"]["code"] == 1  # fewer episodes flown than asked for
            return
        assert summary["test"]["code"] == 0, summary["test"]["output"]
        assert summary["episodes"][0]["outcome"] in analyse.OUTCOMES
        # Any outcome of flight: the shipped pursuer was not trained for QEMU's extra delay (it crashed in 2 of 4
        # episodes, docs/reliability.md). What must hold: an aborted episode failed safe, and every failsafe landed.
        if summary["episodes"][0]["outcome"] == "aborted":
            assert summary["landings"], summary["events"]
        assert all(r["ok"] for r in summary["landings"]), summary["landings"]

    summary = realtime.judge_flights(fly, check, "QEMU session")
    if "outcome" not in summary["episodes"][0]:
        pytest.skip("QEMU could not keep the firmware's input fresh enough to arm on this machine")


@pytest.mark.skipif(not NAMESPACE, reason="needs root and unshare")
def test_natnet_mocap_source_flies_an_episode(built, tmp_path):
    """`--mocap natnet`: the lab's data path dry — a NatNet stand-in fed by the vehicle multicasts NatNet frames on
    239.255.42.99:1511 and the NatNet client publishes them as NC_MOCAP; the episodes fly on them. Two episodes, of
    which one must fly to its end: on a loaded 2-core machine a stall of the extra hop can leave the estimate
    coasting past `flight_coast_max_s`, a failsafe (one CI run aborted at 0.13 s), which must then land."""
    def fly(attempt: int) -> dict:
        return gs_run(tmp_path / f"natnet-{attempt + 1}", "--mocap", "natnet", "--episodes", "2")

    def check(summary: dict) -> None:
        assert summary["test"]["code"] == 0, summary["test"]["output"]
        outcomes = [e["outcome"] for e in summary["episodes"]]
        assert len(outcomes) == 2 and set(outcomes) <= set(analyse.OUTCOMES), summary["episodes"]
        assert any(o != "aborted" for o in outcomes), summary["episodes"]
        assert all(r["ok"] for r in summary["landings"]), summary["landings"]
        processes = summary["processes"]["processes"]
        assert {"natnet_sim", "mocap"} <= set(processes) and all(p["exit_code"] == 0 for p in processes.values())
        client = processes["mocap"]["final_stats"]  # the NatNet client stood in for the source
        assert client["natnet_version"] and client["frames_published"] > 100
        assert summary["channels"]["NC_MOCAP"]["rate_hz"] > 150

    realtime.judge_flights(fly, check, "NatNet session")
