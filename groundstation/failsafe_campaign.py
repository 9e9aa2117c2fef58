"""`python -m netcatch.groundstation.failsafe_campaign` (`make failsafe`): many failsafes at random moments of real
episodes, judged by their physical outcome. For each fault it flies one `netcatch gs run` session with the fault
injected into every episode at a time drawn uniformly in --window (seconds into the episode; an episode that ends
before its draw gets no injection), then reads every failsafe landing from the session log
(groundstation/landing.py: tilt from the vehicle's true attitude, touchdown speed, where the motors stopped) and
prints the table of docs/reliability.md. Exit 0 only when every failsafe met the goal (tilt below 10 deg within
0.5 s, touchdown at <= 1 m/s, motors off only on the ground).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
import typing
from pathlib import Path

from netcatch.groundstation import landing
from netcatch.layout import REPO, write_atomic

FAULTS = ("link-drop", "mocap-dropout", "kill-evader", "kill-estimator")


def run_fault(fault: str, episodes: int, window: str, seed: int, out: Path, extra: list[str]) -> dict[str, typing.Any]:
    folder = out / fault
    argv = [sys.executable, "-m", "netcatch.cli", "gs", "run", "--episodes", str(episodes), "--inject",
            f"{fault}@{window}", "--inject-every-episode", "--no-render", "--seed", str(seed), "--out", str(folder),
            *extra]
    t0 = time.monotonic()
    result = subprocess.run(argv, cwd=REPO, capture_output=True, text=True)
    summary_file = folder / "summary.json"
    if not summary_file.exists():
        raise RuntimeError(f"{fault}: the session left no summary (exit {result.returncode}):\n"
                           f"{result.stdout[-2000:]}{result.stderr[-2000:]}")
    summary = json.loads(summary_file.read_text())
    rows = [r for r in summary["landings"] if r["fault"] == fault]
    injected = len((summary.get("processes") or {}).get("injected", []))
    print(f"{fault}: {injected} injections, {len(rows)} failsafe landings, {sum(r['ok'] for r in rows)} met the goal "
          f"({time.monotonic() - t0:.0f} s)", flush=True)
    return {"fault": fault, "injected": injected, "rows": rows, "exit_code": result.returncode,
            "outcomes": [e.get("outcome") for e in summary["episodes"]]}


def markdown(results: list[dict[str, typing.Any]]) -> str:
    rows = [r for res in results for r in res["rows"]]
    tab = landing.table(rows)
    lines = ["| fault | injections | failsafe landings | level < 10 deg within 0.5 s | worst time to level s | "
             "worst tilt after 0.5 s deg | touchdown m/s median / max (vertical) | floor hits > 1 m/s | "
             "motors off in the air | worst drift m | left the arena (no walls in the model) |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for res in [*results, {"fault": "all", "injected": sum(r["injected"] for r in results)}]:
        t = tab.get(res["fault"])
        if t is None:
            continue
        lines.append(f"| {res['fault']} | {res['injected']} | {t['n']} | {t['level_within_0_5_s']} | "
                     f"{t['level_after_s_max']} | {t['max_tilt_after_0_5_s_deg']} | "
                     f"{t['touchdown_vertical_m_s_median']:.2f} / {t['touchdown_vertical_m_s_max']:.2f} | "
                     f"{t['floor_hits_above_1_m_s']} | {t['motors_off_in_air']} | {t['drift_m_max']} | "
                     f"{t['left_arena']} |"
                     if t["touched_down"] else f"| {res['fault']} | {res['injected']} | {t['n']} | - | - | - | - | - "
                     "| - | - | - |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m netcatch.groundstation.failsafe_campaign", description=__doc__)
    ap.add_argument("--faults", default=",".join(FAULTS), help="comma-separated (default: %(default)s)")
    ap.add_argument("--episodes", type=int, default=50, help="episodes per fault (default: %(default)s)")
    ap.add_argument("--window", default="0.2-3.0", help="injection time range in the episode, s (default: %(default)s)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--out", type=Path, default=REPO / "runs" / "failsafe")
    ap.add_argument("--target", default="host", choices=("host", "qemu"))
    args = ap.parse_args(argv)
    faults = [f for f in args.faults.split(",") if f]
    unknown = [f for f in faults if f not in FAULTS]
    if unknown or args.episodes < 1:
        print(f"failsafe_campaign: unknown fault {unknown} (one of {', '.join(FAULTS)}) or --episodes < 1",
              file=sys.stderr)
        return 2
    args.out.mkdir(parents=True, exist_ok=True)
    results = []
    try:
        for k, fault in enumerate(faults):
            results.append(run_fault(fault, args.episodes, args.window, args.seed + k, args.out,
                                     ["--target", args.target]))
    except RuntimeError as exc:
        print(f"failsafe_campaign: {exc}", file=sys.stderr)
        return 1
    table = markdown(results)
    print(table)
    write_atomic(args.out / "campaign.json", json.dumps({"args": vars(args) | {"out": str(args.out)},
                                                         "results": results}, indent=1))
    write_atomic(args.out / "campaign.md", table)
    rows = [r for res in results for r in res["rows"]]
    return 0 if rows and all(r["ok"] for r in rows) else 1


if __name__ == "__main__":
    raise SystemExit(main())
