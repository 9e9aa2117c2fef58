"""Pictures of an evaluation (`netcatch eval --plot DIR`): episodes in 3D with the net at the catch,
distance to the net over time, and the time-to-catch histogram. Files are written atomically."""

from __future__ import annotations

import typing
from pathlib import Path

import numpy as np

from netcatch import params as params_mod
from netcatch.layout import atomic_path


def _save(fig: typing.Any, path: Path) -> Path:
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    return path


def write_plots(params: params_mod.Params, arena_name: str, pursuer_spec: str, evader_spec: str,
                rec: dict[str, np.ndarray], metrics: dict[str, typing.Any], out_dir: Path) -> list[Path]:
    """The first episodes of `rec` (evaluate.record_trajectories), one PNG each, and the time-to-catch histogram of
    `metrics`, into out_dir."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from netcatch.training import task

    arena = params.arena(arena_name)
    dt = params.dt_env_s
    written = []
    for i in range(rec["position"].shape[1]):
        reasons = rec["reason"][:, i]
        ended = np.nonzero(reasons != task.RUNNING)[0]
        end = int(ended[0]) if ended.size else len(reasons) - 1
        reason = task.DONE_REASONS[int(reasons[end])]
        pos = np.concatenate([rec["initial"][i][None], rec["position"][: end + 1, i]])
        fig = plt.figure(figsize=(11, 4.8))
        ax = fig.add_subplot(1, 2, 1, projection="3d")
        ax.plot(*pos[:, 0].T, color="tab:blue", label=f"pursuer ({pursuer_spec})")
        ax.plot(*pos[:, 1].T, color="tab:orange", label=f"evader ({evader_spec})")
        ax.scatter(*pos[0, 0], color="tab:blue", marker="o")
        ax.scatter(*pos[0, 1], color="tab:orange", marker="o")
        if reason == "catch":
            axis, up = rec["net_axis"][end, i], rec["net_up"][end, i]
            centre = pos[-1, 0] + rec["net_radius_m"] * axis
            side = np.cross(up, axis)
            angle = np.linspace(0, 2 * np.pi, 60)
            rim = centre + rec["net_radius_m"] * (np.cos(angle)[:, None] * side + np.sin(angle)[:, None] * up)
            ax.plot(*rim.T, color="tab:green", label="net at the catch")
        half = 0.5 * arena.size_xy_m
        ax.set(xlim=(-half, half), ylim=(-half, half), zlim=(0, arena.height_m), xlabel="x (m)", ylabel="y (m)",
               zlabel="z (m)", title=f"episode {i}: {reason} at {(end + 1) * dt:.2f} s")
        ax.legend(loc="upper left", fontsize=8)
        ax2 = fig.add_subplot(1, 2, 2)
        t = np.arange(1, end + 2) * dt
        ax2.plot(t, rec["distance"][: end + 1, i], color="tab:purple")
        ax2.axhline(params.task.capture_distance_m, color="gray", linestyle="--", label="capture distance")
        ax2.set(xlabel="time (s)", ylabel="evader to net (m)", yscale="log", title="distance to the net")
        ax2.legend(fontsize=8)
        fig.tight_layout()
        written.append(_save(fig, out_dir / f"episode_{i:02d}.png"))
        plt.close(fig)

    fig, ax = plt.subplots(figsize=(6, 4))
    times = np.asarray(metrics["catch_times_s"])
    ax.hist(times, bins=np.arange(0, params.task.episode_s + dt, 0.25), color="tab:blue")
    ax.set(xlabel="time to catch (s)", ylabel="episodes",
           title=f"{pursuer_spec} vs {evader_spec} ({arena_name}): {len(times)} catches of {metrics['episodes']}")
    fig.tight_layout()
    written.append(_save(fig, out_dir / "time_to_catch.png"))
    plt.close(fig)
    return written
