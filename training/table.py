"""`netcatch table`: every available pairing in one or both arenas, in the seed paper's layout.

Pursuer blocks PP, FRPN (and the learned pursuer when a checkpoint is given), evader columns Hover,
APF (and the learned evader), small arena then large arena; each cell is "ours (paper)". Writes
DIR/table.md and the JSON of every pairing (DIR/ARENA_PURSUER_vs_EVADER.json).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import typing
from pathlib import Path

from netcatch import params as params_mod
from netcatch.layout import write_atomic

# Seed paper, Table "Performances of the pursuer and the evader": per (pursuer, evader, arena)
# catch, evade, of which timeout, pursuer crash, evader crash (None where the paper prints "-"),
# double crash (all %), time to catch mean and std (s).
PAPER: dict[tuple[str, str, str], tuple[float, float, float, float, float | None, float, float, float]] = {
    ("pp", "hover", "small"): (96.4, 0.0, 0.0, 0.0, None, 3.6, 2.05, 1.66),
    ("pp", "apf", "small"): (19.5, 47.9, 0.0, 47.9, 32.0, 0.6, 8.29, 3.48),
    ("pp", "learned", "small"): (58.3, 40.0, 0.8, 39.3, 0.6, 1.0, 5.29, 4.05),
    ("pp", "hover", "large"): (100.0, 0.0, 0.0, 0.0, None, 0.0, 6.65, 3.90),
    ("pp", "apf", "large"): (15.9, 66.6, 0.0, 53.2, 25.9, 0.3, 8.72, 2.94),
    ("pp", "learned", "large"): (24.6, 74.6, 1.1, 73.5, 0.3, 0.5, 8.32, 3.11),
    ("frpn", "hover", "small"): (97.4, 0.1, 0.0, 0.1, None, 2.5, 2.03, 1.33),
    ("frpn", "apf", "small"): (19.6, 43.1, 1.2, 42.0, 36.4, 0.8, 8.49, 3.15),
    ("frpn", "learned", "small"): (37.7, 59.9, 0.1, 59.8, 1.3, 1.1, 6.88, 4.03),
    ("frpn", "hover", "large"): (97.5, 0.0, 0.0, 0.0, None, 2.5, 2.70, 1.29),
    ("frpn", "apf", "large"): (68.8, 1.0, 0.0, 1.0, 30.2, 0.0, 4.97, 3.44),
    ("frpn", "learned", "large"): (49.2, 47.3, 20.2, 27.1, 3.2, 0.3, 6.72, 3.67),
    ("learned", "hover", "small"): (90.7, 6.6, 1.0, 5.6, None, 0.4, 2.62, 2.76),
    ("learned", "apf", "small"): (71.8, 6.9, 0.3, 6.6, 20.3, 1.0, 4.18, 3.89),
    ("learned", "learned", "small"): (78.8, 16.5, 2.3, 14.2, 4.1, 0.6, 3.78, 3.60),
    ("learned", "hover", "large"): (20.7, 75.6, 74.0, 1.6, None, 3.7, 8.96, 2.46),
    ("learned", "apf", "large"): (34.0, 50.4, 8.1, 42.3, 15.4, 0.2, 7.61, 3.55),
    ("learned", "learned", "large"): (66.5, 31.9, 14.7, 17.2, 1.5, 0.1, 6.62, 3.34),
}
ROWS = (
    ("Catch rate (%)", "catch_rate", True),
    ("Evade rate (%)", "evade_rate", True),
    ("of which timeout", "timeout_rate", True),
    ("Pursuer crash", "pursuer_crash_rate", True),
    ("Evader crash", "evader_crash_rate", True),
    ("Double crash", "double_crash_rate", True),
    ("Time to catch mean (s)", "ttc_censored_mean_s", False),
    ("Time to catch std (s)", "ttc_censored_std_s", False),
)
LABELS = {"pp": "PP", "frpn": "FRPN", "learned": "learned", "hover": "Hover", "apf": "APF"}


def render(results: dict[tuple[str, str, str], dict[str, typing.Any]], arenas: list[str], pursuers: list[str],
           evaders: list[str]) -> str:
    """Markdown: one block per pursuer, columns evader x arena, cells 'ours (paper)'."""
    columns = [(arena, e) for arena in arenas for e in evaders]
    head = "| | " + " | ".join(f"{arena} {LABELS[e]}" for arena, e in columns) + " |"
    lines = ["Each cell: ours (paper). Rates in %, with 95 % intervals in the JSON files.", ""]
    for p in pursuers:
        lines += [f"**{LABELS[p]}**", "", head, "|---" * (len(columns) + 1) + "|"]
        for row_i, (label, key, is_rate) in enumerate(ROWS):
            cells = []
            for arena, e in columns:
                m = results.get((p, e, arena))
                paper = PAPER.get((p, e, arena))
                ours = "n/a" if m is None else (f"{100 * m[key]:.1f}" if is_rate else f"{m[key]:.2f}")
                ref = "-" if paper is None or paper[row_i] is None else (
                    f"{paper[row_i]:.1f}" if is_rate else f"{paper[row_i]:.2f}")
                cells.append(f"{ours} ({ref})")
            lines.append(f"| {label} | " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines)


def main(argv: list[str] | None, load_policy: typing.Callable[..., typing.Any]) -> int:
    """`netcatch table`; `load_policy` reads the checkpoints (evaluate.PolicyLoader; netcatch/cli.py passes
    policy_specs')."""
    parser = argparse.ArgumentParser(prog="netcatch table", description=__doc__.split("\n\n")[0],
                                     epilog=__doc__.split("\n\n", 1)[1])
    parser.add_argument("--arena", choices=[*params_mod.ARENAS, "both"], default="both")
    parser.add_argument("--pursuer-checkpoint", default=None, help="learned pursuer (adds the learned block)")
    parser.add_argument("--evader-checkpoint", default=None, help="learned evader (adds the learned column)")
    parser.add_argument("--episodes", type=int, default=10000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--chunk", type=int, default=2000)
    parser.add_argument("--out", type=Path, required=True, help="folder for table.md and the JSON files")
    parser.add_argument("--params", type=Path, default=None, help="parameter file (default: params.toml)")
    args = parser.parse_args(argv)
    from netcatch.training import evaluate, policies

    arenas = list(params_mod.ARENAS) if args.arena == "both" else [args.arena]
    pursuers = {"pp": "pp", "frpn": "frpn"} | ({"learned": args.pursuer_checkpoint} if args.pursuer_checkpoint else {})
    evaders = {"hover": "hover", "apf": "apf"} | ({"learned": args.evader_checkpoint} if args.evader_checkpoint else {})
    results = {}
    t0 = time.perf_counter()
    try:
        p = params_mod.load(args.params)
        for arena in arenas:  # every policy must load before hours of episodes start
            for spec in pursuers.values():
                load_policy(spec, "pursuer", p, arena)
            for spec in evaders.values():
                load_policy(spec, "evader", p, arena)
        for arena in arenas:
            for p_name, p_spec in pursuers.items():
                for e_name, e_spec in evaders.items():
                    m = evaluate.evaluate(p, arena, p_spec, e_spec, args.episodes, args.seed, load_policy, args.chunk)
                    results[(p_name, e_name, arena)] = m
                    write_atomic(args.out / f"{arena}_{p_name}_vs_{e_name}.json", json.dumps(m, indent=2) + "\n")
                    print(f"{arena:>5} {p_name:>7} vs {e_name:<7} catch {100 * m['catch_rate']:5.1f} %  "
                          f"({m['elapsed_s']:.1f} s, {m['env_steps_per_s']:,.0f} env steps/s)", flush=True)
    except (params_mod.ParamsError, policies.PolicyLoadError) as err:
        print(f"netcatch table: error: {err}", file=sys.stderr)
        return 2
    text = render(results, arenas, list(pursuers), list(evaders))
    elapsed = time.perf_counter() - t0
    header = (f"# Results table\n\n`netcatch table --arena {args.arena} --episodes {args.episodes} --seed {args.seed}`"
              f", {elapsed:.0f} s.\n\n")
    write_atomic(args.out / "table.md", header + text)
    print(f"wrote {args.out / 'table.md'} ({elapsed:.0f} s in all)")
    return 0
