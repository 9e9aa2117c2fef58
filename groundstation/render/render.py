"""Python side of nc_render, the OSMesa trajectory renderer (nc_render*.c, built by the Makefile here).

`build()` compiles it (plain and ASan/UBSan) into build/groundstation/; `render()` draws one episode CSV
(the format of `netcatch sil --trajectories`: columns found by header name) to three PNG views,
OUT_PREFIX_perspective.png, OUT_PREFIX_top.png and OUT_PREFIX_side.png (and OUT_PREFIX.png, the three side
by side, with combined=True). `python -m netcatch.groundstation.render [nc_render options] CSV OUT_PREFIX`
builds and runs it from the command line.
"""

from __future__ import annotations

import logging
import os
import subprocess
import sys
from pathlib import Path

from netcatch.layout import REPO

HERE = Path(__file__).resolve().parent
OUT_DIR = REPO / "build" / "groundstation"
PARAMS_INCLUDE = REPO / "build" / "include"
HEADER = PARAMS_INCLUDE / "netcatch_params.h"
ARENAS = ("small", "large")
OUTCOMES = ("catch", "pursuer_crash", "evader_crash", "double_crash", "timeout", "none")
VIEWS = ("perspective", "top", "side")

log = logging.getLogger(__name__)


class RenderError(RuntimeError):
    """nc_render could not be built, or it refused or failed to render (the message carries its output)."""


def _make(args: list[str], cwd: Path, what: str) -> None:
    try:
        proc = subprocess.run(["make", "-s", *args], cwd=cwd, capture_output=True, text=True, timeout=600)
    except (OSError, subprocess.TimeoutExpired) as err:
        raise RenderError(f"{what}: {err}") from err
    if proc.returncode != 0:
        raise RenderError(f"{what} failed (exit {proc.returncode}):\n{proc.stdout}{proc.stderr}".rstrip())


def build(sanitize: bool = False) -> Path:
    """Compile nc_render and nc_render_sanitize (make is incremental); the path of the one asked for."""
    if not HEADER.exists():
        _make(["header"], REPO, "make header (build/include/netcatch_params.h)")
    _make(["-C", str(HERE), f"OUT={OUT_DIR}", f"PARAMS_INCLUDE={PARAMS_INCLUDE}"], REPO, "building nc_render")
    return OUT_DIR / ("nc_render_sanitize" if sanitize else "nc_render")


def output_paths(out_prefix: Path, combined: bool = False) -> list[Path]:
    """The files render() writes for out_prefix, views first."""
    prefix = str(out_prefix)
    paths = [Path(f"{prefix}_{view}.png") for view in VIEWS]
    return [*paths, Path(f"{prefix}.png")] if combined else paths


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env.setdefault("GALLIUM_DRIVER", "llvmpipe")
    return env


def render(csv: Path, out_prefix: Path, arena: str = "small", outcome: str = "none", width: int = 1024,
           height: int = 768, *, title: str | None = None, combined: bool = False, supersample: int | None = None,
           binary: Path | None = None, timeout_s: float = 300.0) -> list[Path]:
    """Render the episode in csv; returns the PNG paths. Raises RenderError (with nc_render's stderr) on failure.

    GALLIUM_DRIVER is set to llvmpipe unless the environment already sets it; out_prefix's folder is created.
    binary: an nc_render to run instead of build()'s (e.g. build(sanitize=True)).
    """
    if arena not in ARENAS:
        raise RenderError(f"arena must be one of {', '.join(ARENAS)}, not {arena!r}")
    if outcome not in OUTCOMES:
        raise RenderError(f"outcome must be one of {', '.join(OUTCOMES)}, not {outcome!r}")
    exe = binary if binary is not None else build()
    cmd = [str(exe), "--arena", arena, "--outcome", outcome, "--width", str(width), "--height", str(height)]
    if title is not None:
        cmd += ["--title", title]
    if combined:
        cmd.append("--combined")
    if supersample is not None:
        cmd += ["--supersample", str(supersample)]
    cmd += ["--", str(csv), str(out_prefix)]
    Path(out_prefix).parent.mkdir(parents=True, exist_ok=True)
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, env=_env(), timeout=timeout_s)
    except (OSError, subprocess.TimeoutExpired) as err:
        raise RenderError(f"nc_render: {err}") from err
    if proc.returncode != 0:
        raise RenderError(f"nc_render failed (exit {proc.returncode}): {proc.stderr.strip()}")
    for line in proc.stderr.splitlines():
        log.warning("%s", line)
    return output_paths(Path(out_prefix), combined)


def main(argv: list[str] | None = None) -> int:
    """Build nc_render and run it with argv (its own options: see `--help`)."""
    args = sys.argv[1:] if argv is None else argv
    try:
        exe = build()
    except RenderError as err:
        print(err, file=sys.stderr)
        return 1
    return subprocess.run([str(exe), *args], env=_env(), check=False).returncode
