"""`netcatch bench gs`: a headless session of N episodes (groundstation/session.py), then its latency, jitter and
per-process CPU figures from the session's summary."""

from __future__ import annotations

import argparse
import json
import os

from netcatch.groundstation import session, session_folder
from netcatch.layout import REPO
from netcatch.machine import cpu_name


def main(argv: list[str] | None = None) -> int:
    """`netcatch bench gs`: a session of N episodes, then its latency, jitter and per-process CPU figures."""
    ap = argparse.ArgumentParser(prog="netcatch bench gs", description="ground-station latency, jitter and CPU "
                                 "per process, measured on a headless session over loopback multicast")
    ap.add_argument("--episodes", type=int, default=5)
    ap.add_argument("--out", default=str(REPO / "runs" / "gs" / "bench"))
    args, rest = ap.parse_known_args(argv)
    code = session.main(["--episodes", str(args.episodes), "--out", args.out, "--no-render", *rest])
    out = session_folder.resolve_out(args.out)
    if not (out / "summary.json").exists():
        return code or 1
    s = json.loads((out / "summary.json").read_text())
    t = s["timing"]
    print(f"machine: {cpu_name()}, {os.cpu_count()} cores; loopback udpm in a private namespace")
    rows = [("mocap frame -> command at the vehicle (beyond modelled)", t["mocap_to_command_ms"]),
            *[(k.replace("_", " "), v) for k, v in t["parts_ms"].items()],
            ("100 Hz loop jitter, abs(period - 10 ms)", t["loop_jitter_ms"])]
    for name, st in rows:
        if st:
            print(f"  {name:58s} median {st['median']:.3f} ms  p99 {st['p99']:.3f} ms  max {st['max']:.3f} ms  "
                  f"(n={st['n']})")
    for name, pr in (s["processes"] or {}).get("processes", {}).items():
        print(f"  CPU {name:12s} {pr['cpu_percent']} % of one core over {pr['wall_s']} s")
    return code
