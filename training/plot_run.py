"""`netcatch plot RUN_DIR`: learning curves of a training run, or a population's game, as PNG.

A training run: learning_curves.png: both agents' episode return and the episode length over
environment steps (the seed paper's learning-curve figure); rates.png: catch and crash rates during
training and, from eval.csv, the learned policies' catch rates against the heuristics.
A population (`netcatch population`): payoff.png: the pursuer's win rate (caught or evader
crashed) of every pursuer against every evader as a heatmap, with the last Nash mixtures beside it;
mixtures.png: each side's Nash mixture after every round.
"""

from __future__ import annotations

# matplotlib (and, for a population, the training modules) are imported inside the functions that draw: `--help`
# and argument errors answer without loading them.
import argparse
import csv
import sys
from pathlib import Path

import numpy as np

from netcatch.training.plots import _save


def read_csv(path: Path) -> dict[str, np.ndarray]:
    with path.open() as fh:
        rows = list(csv.DictReader(fh))
    if not rows:
        return {}
    return {k: np.asarray([float(r[k]) for r in rows]) for k in rows[0]}


def smooth(x: np.ndarray, window: int = 10) -> np.ndarray:
    if len(x) < window:
        return x
    return np.convolve(x, np.ones(window) / window, mode="valid")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="netcatch plot", description=__doc__.split("\n\n")[0],
                                     epilog=__doc__.split("\n\n", 1)[1])
    parser.add_argument("run_dir", type=Path, help="a `netcatch train` or `netcatch population` output folder")
    parser.add_argument("--out", type=Path, default=None, help="folder for the PNGs (default: RUN_DIR)")
    args = parser.parse_args(argv)
    if (args.run_dir / "population.json").exists():
        return plot_population(args.run_dir, args.out or args.run_dir)
    metrics_path = args.run_dir / "metrics.csv"
    if not metrics_path.exists():
        print(f"netcatch plot: error: {metrics_path} not found (is {args.run_dir} a training run?)", file=sys.stderr)
        return 2
    m = read_csv(metrics_path)
    if not m:
        print(f"netcatch plot: error: {metrics_path} has no rows yet", file=sys.stderr)
        return 2
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = args.out or args.run_dir
    steps = m["env_steps"]

    def curve(ax: plt.Axes, key: str, label: str, color: str) -> None:
        if key in m:
            y = smooth(m[key])
            ax.plot(steps[len(steps) - len(y):], y, label=label, color=color)

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4))
    curve(ax1, "pursuer_episode_return", "pursuer", "tab:blue")
    curve(ax1, "evader_episode_return", "evader", "tab:orange")
    ax1.set(xlabel="environment steps", ylabel="episode return", title="return (10-iteration mean)")
    ax1.legend()
    curve(ax2, "episode_length", "episode length", "tab:green")
    ax2.set(xlabel="environment steps", ylabel="steps (10 ms)", title="episode length")
    fig.tight_layout()
    written = [_save(fig, out / "learning_curves.png")]
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(7, 4))
    for key, color in (("catch_rate", "tab:blue"), ("pursuer_crash_rate", "tab:red"),
                       ("evader_crash_rate", "tab:orange"), ("timeout_rate", "tab:gray")):
        curve(ax, key, f"training {key.replace('_', ' ')}", color)
    eval_path = args.run_dir / "eval.csv"
    if eval_path.exists():
        ev = read_csv(eval_path)
        for key in [k for k in ev if k.endswith("_catch")]:
            ax.plot(ev["env_steps"], ev[key], marker="o", linestyle="--", label=f"eval {key.replace('_', ' ')}")
    ax.set(xlabel="environment steps", ylabel="rate", ylim=(0, 1), title="outcomes during training")
    ax.legend(fontsize=7)
    fig.tight_layout()
    written.append(_save(fig, out / "rates.png"))
    plt.close(fig)
    for path in written:
        print(f"wrote {path}")
    return 0


def plot_population(folder: Path, out: Path) -> int:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from netcatch.training import population

    try:
        pop = population.Population.read(folder / population.FILE_NAME)
    except population.PopulationError as err:
        print(f"netcatch plot: error: {err}", file=sys.stderr)
        return 2
    payoff = pop.payoff()
    x, y, value = population.nash(payoff)
    names = {side: [m["name"] for m in pop.members[side]] for side in population.SIDES}
    fig, ax = plt.subplots(figsize=(3.5 + 0.75 * len(names["evader"]), 1.6 + 0.5 * len(names["pursuer"])))
    image = ax.imshow(payoff, cmap="viridis", vmin=0.0, vmax=1.0, aspect="auto")
    for (i, j), v in np.ndenumerate(payoff):
        ax.text(j, i, f"{v:.2f}", ha="center", va="center", fontsize=7, color="white" if v < 0.6 else "black")
    ax.set_xticks(range(len(names["evader"])), [f"{n}\n{w:.2f}" for n, w in zip(names["evader"], y, strict=True)],
                  fontsize=7, rotation=45)
    ax.set_yticks(range(len(names["pursuer"])), [f"{n} {w:.2f}" for n, w in zip(names["pursuer"], x, strict=True)],
                  fontsize=7)
    ax.set(xlabel="evader (Nash weight)", ylabel="pursuer (Nash weight)",
           title=f"pursuer wins, {pop.settings['episodes']} episodes each; value {value:.3f}")
    ax.title.set_fontsize(9)
    fig.colorbar(image, ax=ax, label="pursuer win rate")
    fig.tight_layout()
    written = [_save(fig, out / "payoff.png")]
    plt.close(fig)

    fig, axes = plt.subplots(1, 2, figsize=(13, 4))
    for ax, side in zip(axes, population.SIDES, strict=True):
        rounds = [0] + [r["round"] for r in pop.rounds]
        weights = np.zeros((len(rounds), len(names[side])))
        # Round 0: the members at the start (the heuristics and any given ones), before any response joined.
        start = [len(names[s]) - sum(r["side"] == s for r in pop.rounds) for s in population.SIDES]
        weights[0, :start[population.SIDES.index(side)]] = population.nash(
            payoff[:start[0], :start[1]])[population.SIDES.index(side)]
        for k, r in enumerate(pop.rounds, start=1):
            mixture = r[f"{side}_mixture"]
            weights[k, :len(mixture)] = mixture
        bottom = np.zeros(len(rounds))
        for m, name in enumerate(names[side]):
            ax.bar(rounds, weights[:, m], bottom=bottom, label=name, width=0.8)
            bottom += weights[:, m]
        ax.set(xlabel="round (the mixture after it)", ylabel="Nash weight", ylim=(0, 1), title=f"{side} mixture",
               xticks=rounds)
        ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    fig.tight_layout()
    written.append(_save(fig, out / "mixtures.png"))
    plt.close(fig)
    for path in written:
        print(f"wrote {path}")
    return 0
