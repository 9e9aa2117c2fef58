"""nc_stallmon, the session's witness of the machine: stalls injected on each CPU (a busy loop at the same top
SCHED_FIFO priority, pinned to the CPU, as a hypervisor holding that virtual CPU would) are seen on that CPU, with
their length, over real udpm multicast in a private namespace and in its exit line; and analyse.py puts an abort
down to the machine only when a long enough stall came just before it."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import textwrap
from types import SimpleNamespace

import pytest

from netcatch import params as params_mod
from netcatch.groundstation import analyse

from .conftest import REPO

BUILD = REPO / "build" / "groundstation"
ROOT = shutil.which("unshare") is not None and os.geteuid() == 0


@pytest.fixture(scope="module")
def built():
    subprocess.run(["make", "-s", "lcm", "groundstation"], cwd=REPO, check=True, capture_output=True, timeout=900)


def test_help_and_bad_options_are_clear(built):
    out = subprocess.run([BUILD / "nc_stallmon", "--help"], capture_output=True, text=True, timeout=10)
    assert out.returncode == 0 and "--report-us" in out.stdout
    for bad in (["--period-us", "ten"], ["--report-us", "50"], ["--period-us"], ["--frobnicate"]):
        out = subprocess.run([BUILD / "nc_stallmon", *bad], capture_output=True, text=True, timeout=10)
        assert out.returncode == 2 and "nc_stallmon:" in out.stderr, (bad, out.stderr)


# The stalls: [[cpu, ms], ...] in turn, busy at the top SCHED_FIFO priority pinned to that CPU. Prints what it did.
INJECT = textwrap.dedent("""
    import json, os, sys, time
    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(os.sched_get_priority_max(os.SCHED_FIFO)))
    done = []
    for cpu, ms in json.loads(sys.argv[1]):
        time.sleep(0.25)
        os.sched_setaffinity(0, {cpu})
        time.sleep(0.01)  # now running there
        t0, w0 = time.monotonic(), time.time()
        while time.monotonic() - t0 < ms * 1e-3:
            pass
        done.append({"cpu": cpu, "ms": ms, "start_utime": int(w0 * 1e6), "end_utime": int(time.time() * 1e6)})
    print(json.dumps(done))
""")

# Inside the namespace: nc_stallmon (under ASan/UBSan) on udpm, a subscriber recording NC_HOST_STALL, and a
# the injector in a process of its own (a thread of this one would give up the GIL to the pump every 5 ms).
# Prints one JSON line.
DRIVER = textwrap.dedent("""
    import json, os, signal, subprocess, sys, threading, time
    import lcm
    from netcatch.groundstation import messages
    url, stallmon, plan, inject = messages.SESSION_URL, sys.argv[1], sys.argv[2], sys.argv[3]
    lc = lcm.LCM(url)
    got, receiver = [], messages.Receiver()
    def on_stall(channel, data):
        m = receiver.decode(channel, data)
        got.append({"utime": m.utime, "cpu": m.cpu, "source": m.source, "lost_us": m.lost_us, "over_us": m.over_us,
                    "priority": m.priority, "seq": m.seq})
    lc.subscribe("NC_HOST_STALL", on_stall)
    done = threading.Event()
    def pump():
        while not done.is_set():
            lc.handle_timeout(20)
    threading.Thread(target=pump, daemon=True).start()
    mon = subprocess.Popen([stallmon, "--lcm-url", url, "--report-us", "5000"], stdout=subprocess.PIPE, text=True)
    started = time.monotonic()
    time.sleep(0.3)
    injector = subprocess.run([sys.executable, inject, plan], capture_output=True, text=True, timeout=60, check=True)
    injected = json.loads(injector.stdout)
    time.sleep(0.3)
    mon.send_signal(signal.SIGTERM)
    out, _ = mon.communicate(timeout=10)
    ran_s = time.monotonic() - started
    time.sleep(0.1)
    done.set()
    print(json.dumps({"rc": mon.returncode, "exit": json.loads(out.strip().splitlines()[-1]), "got": got,
                      "injected": injected, "ran_s": ran_s}))
""")


@pytest.mark.skipif(not ROOT, reason="needs root (SCHED_FIFO) and unshare")
def test_stalls_injected_on_each_cpu_are_seen_there_with_their_length(built, tmp_path):
    cpus = sorted(os.sched_getaffinity(0))[:2]
    plan = [[cpu, ms] for ms in (30, 45) for cpu in cpus]
    driver, inject = tmp_path / "driver.py", tmp_path / "inject.py"
    driver.write_text(DRIVER)
    inject.write_text(INJECT)
    command = (f"ip link set lo up && ip route add 224.0.0.0/4 dev lo && {sys.executable} {driver} "
               f"{BUILD / 'nc_stallmon_sanitize'} '{json.dumps(plan)}' {inject}")
    out = subprocess.run(["unshare", "-n", "sh", "-c", command], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-3000:]
    r = json.loads(out.stdout.strip().splitlines()[-1])
    print("injected:", r["injected"], "\npublished:", r["got"], "\nexit:", r["exit"]["cpus"])
    assert r["rc"] == 0
    top = os.sched_get_priority_max(os.SCHED_FIFO)
    assert r["exit"]["priority"] == top and all(g["priority"] == top for g in r["got"])
    for inj in r["injected"]:  # each stall: on its CPU, about as long, when it ended
        seen = [g for g in r["got"] if g["source"] == 0 and g["cpu"] == inj["cpu"]
                and inj["start_utime"] < g["utime"] <= inj["end_utime"] + 50_000]
        longest = max((g["lost_us"] * 1e-3 for g in seen), default=0.0)  # the host adds stalls of its own
        assert inj["ms"] - 3.0 <= longest <= inj["ms"] + 50.0, (inj, r["got"])
    assert [g["seq"] for g in r["got"]] == list(range(len(r["got"])))
    # The exit line: the same stalls kept (a witness on memq:// has only these), wake-ups at the period.
    assert [s[1:] for s in r["exit"]["stalls"]] == [[g["cpu"], g["source"], g["lost_us"]] for g in r["got"]]
    assert all(g["over_us"] == g["lost_us"] for g in r["got"] if g["source"] == 0)
    assert all(g["lost_us"] >= 5000 and 80_000 <= g["over_us"] <= 200_000 for g in r["got"] if g["source"] == 1)
    for c in r["exit"]["cpus"]:
        assert c["stalls"] >= sum(i["cpu"] == c["cpu"] for i in r["injected"])
        assert c["late_max_us"] >= 29_000 if c["cpu"] in cpus else True
        expected = r["ran_s"] * 1e6 / r["exit"]["period_us"]
        assert 0.8 * expected < c["wakeups"] < 1.05 * expected, (c, r["ran_s"])


def test_an_abort_is_put_down_to_the_machine_only_after_a_long_enough_stall_just_before_it():
    g = params_mod.load().groundstation
    t = 1_800_000_000_000_000
    blame_us, window_us = int(g.host_stall_blame_s * 1e6), int(g.host_stall_window_s * 1e6)
    steal_window_us = int(g.host_steal_window_s * 1e6)
    span_us = 100_000

    def late(end_utime: int, lost_us: int, cpu: int = 1, priority: int = 99) -> tuple[int, SimpleNamespace]:
        return end_utime, SimpleNamespace(utime=end_utime, source=0, lost_us=lost_us, over_us=lost_us, cpu=cpu,
                                          priority=priority)

    def steal(end_utime: int, share: float, cpu: int = 0) -> tuple[int, SimpleNamespace]:
        return end_utime, SimpleNamespace(utime=end_utime, source=1, lost_us=int(share * span_us), over_us=span_us,
                                          cpu=cpu, priority=99)

    outcomes = ["aborted", "aborted", "aborted", "aborted", "catch", "aborted", "aborted", "aborted", "aborted"]
    episodes = [{"episode": k, "outcome": o, "end_utime": t + k * 10_000_000} for k, o in enumerate(outcomes)]
    e = [rec["end_utime"] for rec in episodes]
    spans = (steal_window_us + span_us) // span_us  # the steal spans that end within the window (and the one after)
    heavy = 2.0 * g.host_steal_blame_fraction
    log = {"NC_HOST_STALL": [
        late(e[0] - 20_000, blame_us + 5_000),                # 0: ended 20 ms before the abort: blamed
        late(e[1] - window_us - 50_000, 3 * blame_us),        # 1: over before the window began: not blamed
        late(e[2] + 15_000, 40_000, cpu=0),                   # 2: still stalled when the abort came: blamed
        late(e[3] - 10_000, blame_us - 1),                    # 3: too short: not blamed
        late(e[4] - 10_000, 50_000),                          # 4: a catch is never put down to anything
        late(e[5] - 30_000, blame_us), late(e[5] - 5_000, 2 * blame_us, cpu=0),  # 5: the longest of two
        # 6: the hypervisor took twice the blamed share of CPU 1 over the window: blamed
        *[steal(e[6] - k * span_us, heavy, cpu=1) for k in range(spans)],
        # 7: as much, but all of it before the window: not blamed
        *[steal(e[7] - steal_window_us - (k + 1) * span_us, heavy) for k in range(spans)],
        late(e[8] - 20_000, 5 * blame_us, priority=0),     # 8: seen at ordinary priority: our own load, not blamed
    ]}
    h = analyse.host_stalls(log, episodes, g)
    assert h["aborts_explained"] == [0, 2, 5, 6]
    assert (episodes[0]["machine_stall_ms"], episodes[0]["machine_stall_cpu"]) == ((blame_us + 5_000) / 1e3, 1)
    assert (episodes[2]["machine_stall_ms"], episodes[2]["machine_stall_cpu"]) == (40.0, 0)
    assert (episodes[5]["machine_stall_ms"], episodes[5]["machine_stall_cpu"]) == (2 * blame_us / 1e3, 0)
    assert episodes[6]["machine_stall_cpu"] == 1 and "machine_stall_ms" not in episodes[6]
    assert 0.8 * 100 * heavy <= episodes[6]["machine_steal_percent"] <= 100 * heavy  # 5 of the 6 spans
    assert all("machine_stall_ms" not in episodes[k] and "machine_steal_percent" not in episodes[k]
               for k in (1, 3, 4, 7, 8))
    assert h["stalls"] == 8 and h["at_least_blame"] == 7 and h["max_ms"] == 50.0
    assert h["by_cpu"] == {"1": 6, "0": 2} and h["steal_reports"] == 2 * spans
