"""The ground station's LCM types: generated bindings round-trip in Python (memq://) and from C, malformed
messages are counted and dropped, sequence gaps are counted, and real udpm multicast works across processes
inside a private network namespace."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import textwrap

import lcm
import pytest

from netcatch.groundstation import messages

from .conftest import REPO


@pytest.fixture(scope="module")
def nclcm():
    subprocess.run(["make", "-s", "lcm"], cwd=REPO, check=True, capture_output=True, timeout=300)
    return messages.types()


def sample(nclcm, channel: str, seq: int = 7):
    msg = messages.message_type(channel)()
    msg.utime, msg.seq = 1_700_000_000_123_456, seq
    if channel == "NC_MOCAP":
        msg.frame_number, msg.latency_s, msg.num_bodies = 42, 0.004, 2
        msg.body_id = [1, 2]
        msg.position_m = [[0.5, -1.0, 2.0], [1.5, 0.25, 3.0]]
        msg.quaternion_wxyz = [[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0]]
        msg.tracking_valid = [True, False]
    elif channel == "NC_POLICY_IO":
        msg.state = [i / 8 for i in range(16)]
        msg.input_utime, msg.sent_utime, msg.link_dropped = 1_700_000_000_100_000, 1_700_000_000_110_000, 2
        msg.command, msg.motors_enabled, msg.mode, msg.faults = [9.8125, 0.5, -0.25, 1.0], True, 1, 0
    elif channel in ("NC_HEARTBEAT",):
        msg.process, msg.pid, msg.health, msg.detail, msg.messages_dropped = "estimator", 1234, 0, "ok", 3
    elif channel in ("NC_SUPERVISOR_EVENT",):
        msg.kind, msg.detail, msg.value, msg.episode = "catch", "net", 1.25, 3
    elif channel == "NC_EPISODE":
        msg.episode, msg.pursuer_spawn, msg.evader_spawn = 2, [0.5, -1.0, 1.5, 0.25], [-1.0, 2.0, 2.5, -3.0]
    elif channel == "NC_EVADER":
        msg.policy, msg.position_m = "apf", [1.0, 2.0, 3.0]
    elif channel == "NC_HOST_STALL":
        msg.cpu, msg.source, msg.lost_us, msg.over_us, msg.priority = 1, 1, 31_250, 100_000, 99
    return msg


def test_every_channel_round_trips_over_memq(nclcm):
    lc = lcm.LCM("memq://")
    got = {}
    for channel in messages.CHANNELS:
        lc.subscribe(channel, lambda ch, data: got.__setitem__(ch, data))
    sent = {ch: sample(nclcm, ch) for ch in messages.CHANNELS}
    for ch, msg in sent.items():
        lc.publish(ch, msg.encode())
    for _ in range(len(sent)):
        lc.handle_timeout(100)
    receiver = messages.Receiver()
    for ch, msg in sent.items():
        back = receiver.decode(ch, got[ch])
        assert back.encode() == msg.encode() and back.utime == msg.utime and back.seq == 7
    assert all(s.malformed == 0 for s in receiver.stats.values())


def test_malformed_messages_are_counted_and_dropped(nclcm):
    receiver = messages.Receiver()
    good = sample(nclcm, "NC_POLICY_IO").encode()
    other = sample(nclcm, "NC_HEARTBEAT").encode()
    for bad in (b"", os.urandom(200), good[:20], other):  # empty, random, truncated, wrong fingerprint
        assert receiver.decode("NC_POLICY_IO", bad) is None
    assert receiver.decode("NC_POLICY_IO", good) is not None
    st = receiver.stats["NC_POLICY_IO"]
    assert st.malformed == 4 and st.received == 1


def test_sequence_gaps_and_reordering_are_counted(nclcm):
    receiver = messages.Receiver()
    for seq in (1, 2, 5, 4, 6):
        receiver.decode("NC_HEARTBEAT", sample(nclcm, "NC_HEARTBEAT", seq).encode())
    st = receiver.stats["NC_HEARTBEAT"]
    assert st.gaps == 2 and st.out_of_order == 1 and st.received == 5


def test_c_bindings_encode_what_python_decodes(nclcm, tmp_path):
    import lcm as lcm_pkg

    site = os.path.dirname(os.path.dirname(lcm_pkg.__file__))
    program = tmp_path / "encode.c"
    program.write_text(textwrap.dedent("""
        #include <stdio.h>
        #include <stdlib.h>
        #include "nclcm_policy_io_t.h"
        int main(void) {
            nclcm_policy_io_t m = {0};
            m.utime = 1700000000123456LL; m.seq = 7;
            for (int i = 0; i < 16; i++) m.state[i] = (float)i / 8.0f;
            m.input_utime = 1700000000100000LL; m.sent_utime = 1700000000110000LL; m.link_dropped = 2;
            m.command[0] = 9.8125f; m.command[1] = 0.5f; m.command[2] = -0.25f; m.command[3] = 1.0f;
            m.motors_enabled = 1; m.mode = 1; m.faults = 0;
            int size = nclcm_policy_io_t_encoded_size(&m);
            void *buf = malloc((size_t)size);
            if (nclcm_policy_io_t_encode(buf, 0, size, &m) != size) return 1;
            fwrite(buf, 1, (size_t)size, stdout);
            free(buf);
            return 0;
        }
    """))
    exe = tmp_path / "encode"
    build = subprocess.run(["gcc", "-std=c11", "-Wall", "-Wextra", "-Werror", f"-I{REPO}/build/lcm/c",
                            f"-I{site}/include", str(program), f"{REPO}/build/lcm/c/nclcm_policy_io_t.c",
                            f"-L{site}/lib", "-llcm", f"-Wl,-rpath,{site}/lib", "-o", str(exe)],
                           capture_output=True, text=True)
    assert build.returncode == 0, build.stderr
    data = subprocess.run([str(exe)], capture_output=True, check=True).stdout
    assert data == sample(nclcm, "NC_POLICY_IO").encode()


NAMESPACE_SETUP = "ip link set lo up && ip route add 224.0.0.0/4 dev lo"


@pytest.mark.skipif(shutil.which("unshare") is None or os.geteuid() != 0, reason="needs root and unshare")
def test_udpm_multicast_across_processes_in_a_private_namespace(nclcm, tmp_path):
    """1000 heartbeats at 1 kHz from one process to another over udpm on loopback: none lost."""
    sub = tmp_path / "sub.py"
    sub.write_text(textwrap.dedent(f"""
        import sys, lcm
        sys.path.insert(0, {str(REPO / 'build' / 'lcm' / 'python')!r})
        from netcatch.groundstation import messages
        lc = lcm.LCM({messages.SESSION_URL!r})
        receiver = messages.Receiver()
        lc.subscribe("NC_HEARTBEAT", lambda ch, data: receiver.decode(ch, data))
        open({str(tmp_path / 'ready')!r}, "w").close()
        while lc.handle_timeout(1000) > 0 or "NC_HEARTBEAT" not in receiver.stats:
            pass
        st = receiver.stats["NC_HEARTBEAT"]
        print(st.received, st.gaps, st.malformed)
    """))
    pub = tmp_path / "pub.py"
    pub.write_text(textwrap.dedent(f"""
        import os, sys, time, lcm
        from netcatch.groundstation import messages
        nclcm = messages.types()
        while not os.path.exists({str(tmp_path / 'ready')!r}):
            time.sleep(0.01)
        lc = lcm.LCM({messages.SESSION_URL!r})
        for seq in range(1000):
            m = nclcm.heartbeat_t(); m.utime = int(time.time() * 1e6); m.seq = seq; m.process = "test"
            lc.publish("NC_HEARTBEAT", m.encode())
            time.sleep(0.001)
    """))
    script = f"{NAMESPACE_SETUP} && ({sys.executable} {sub} > {tmp_path / 'out.txt'} &) && {sys.executable} {pub} " \
             f"&& sleep 2.5 && cat {tmp_path / 'out.txt'}"
    out = subprocess.run(["unshare", "-n", "sh", "-c", script], capture_output=True, text=True, timeout=120, cwd=REPO)
    assert out.returncode == 0, out.stderr
    received, gaps, malformed = (int(x) for x in out.stdout.split())
    assert (received, gaps, malformed) == (1000, 0, 0)


ROUND_TRIP_C = """
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
%(includes)s
/* Decode stdin as the named type, encode it again to stdout: the bytes must come back unchanged. */
#define ROUND_TRIP(T) if (strcmp(argv[1], #T) == 0) { \\
        nclcm_##T m; \\
        if (nclcm_##T##_decode(in, 0, n, &m) != n) return 3; \\
        int size = nclcm_##T##_encoded_size(&m); \\
        void *out = malloc((size_t)size); \\
        if (nclcm_##T##_encode(out, 0, size, &m) != size) return 4; \\
        fwrite(out, 1, (size_t)size, stdout); \\
        free(out); \\
        nclcm_##T##_decode_cleanup(&m); \\
        return 0; }
int main(int argc, char **argv) {
    if (argc != 2) return 2;
    static unsigned char in[1 << 16];
    int n = (int)fread(in, 1, sizeof in, stdin);
    %(dispatch)s
    return 5;
}
"""

ROUND_TRIP_CPP = """
#include <cstdio>
#include <cstring>
#include <vector>
%(includes)s
template <class T> int round_trip(const unsigned char *in, int n) {
    T m;
    if (m.decode(in, 0, n) != n) return 3;
    std::vector<unsigned char> out(m.getEncodedSize());
    if (m.encode(out.data(), 0, (int)out.size()) != (int)out.size()) return 4;
    fwrite(out.data(), 1, out.size(), stdout);
    return 0;
}
int main(int argc, char **argv) {
    if (argc != 2) return 2;
    static unsigned char in[1 << 16];
    int n = (int)fread(in, 1, sizeof in, stdin);
    %(dispatch)s
    return 5;
}
"""


def test_every_type_round_trips_through_c_and_cpp(nclcm, tmp_path):
    """Python encodes a sample of every type; the C and the C++ bindings decode it and encode it again, byte for
    byte the same."""
    import lcm as lcm_pkg

    site = os.path.dirname(os.path.dirname(lcm_pkg.__file__))
    names = sorted(set(messages.CHANNELS.values()))
    c_src = tmp_path / "rt.c"
    c_src.write_text(ROUND_TRIP_C % {"includes": "\n".join(f'#include "nclcm_{n}.h"' for n in names),
                                     "dispatch": "\n    ".join(f"ROUND_TRIP({n})" for n in names)})
    cpp_src = tmp_path / "rt.cpp"
    cpp_src.write_text(ROUND_TRIP_CPP % {
        "includes": "\n".join(f'#include "nclcm/{n}.hpp"' for n in names),
        "dispatch": "\n    ".join(f'if (strcmp(argv[1], "{n}") == 0) return round_trip<nclcm::{n}>(in, n);'
                                   for n in names)})
    c_exe, cpp_exe = tmp_path / "rt_c", tmp_path / "rt_cpp"
    build_c = subprocess.run(["gcc", "-std=c11", "-Wall", "-Wextra", "-Werror", f"-I{REPO}/build/lcm/c",
                              f"-I{site}/include", str(c_src), *[f"{REPO}/build/lcm/c/nclcm_{n}.c" for n in names],
                              f"-L{site}/lib", "-llcm", f"-Wl,-rpath,{site}/lib", "-o", str(c_exe)],
                             capture_output=True, text=True)
    assert build_c.returncode == 0, build_c.stderr
    build_cpp = subprocess.run(["g++", "-std=c++17", "-Wall", "-Wextra", "-Werror", f"-I{REPO}/build/lcm/cpp",
                                f"-I{site}/include", str(cpp_src), "-o", str(cpp_exe)], capture_output=True, text=True)
    assert build_cpp.returncode == 0, build_cpp.stderr
    for channel, type_name in messages.CHANNELS.items():
        data = sample(nclcm, channel).encode()
        for exe in (c_exe, cpp_exe):
            back = subprocess.run([str(exe), type_name], input=data, capture_output=True, timeout=30)
            assert back.returncode == 0, (exe.name, type_name, back.returncode)
            assert back.stdout == data, (exe.name, type_name)
        # and a different message of the same type does not come back as this one (the check can fail)
        other = sample(nclcm, channel, seq=8).encode()
        assert subprocess.run([str(c_exe), type_name], input=other, capture_output=True).stdout != data
