"""nc_render, the OSMesa trajectory renderer (groundstation/render/): golden images, content, determinism,
the ASan/UBSan build, the sil CSV format, and bad inputs.

The goldens are tests/goldens/render_catch_{perspective,top,side}.png: a synthetic catch (an evader on a
helix, the pursuer's net closing in on it, 300 rows) rendered at 256x192 with GALLIUM_DRIVER=llvmpipe.
After an intended change of the picture (or a Mesa upgrade that moves pixels), regenerate them with

    NETCATCH_UPDATE_GOLDENS=1 .venv/bin/pytest tests/test_render.py -k golden

look at the new PNGs, and commit them. A mismatch writes the new image next to the test output
(the path is in the failure message) together with a difference mask.
"""

from __future__ import annotations

import math
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from netcatch.groundstation import render as nc_render

from .conftest import REPO

GOLDENS = REPO / "tests" / "goldens"
SIZE = (256, 192)
ENV = {**os.environ, "GALLIUM_DRIVER": "llvmpipe"}
NET_RADIUS_SMALL_M = 0.25  # params.toml [arena_small] net_radius_m (the catch geometry of the synthetic episode)
STATE = ("px", "py", "pz", "vx", "vy", "vz", "qw", "qx", "qy", "qz", "wx", "wy", "wz", "m1", "m2", "m3", "m4")


def synthetic_catch(n: int = 300, dt: float = 0.01) -> list[dict[str, float]]:
    """Evader on a rising helix; the pursuer's net centre (p + R(q) [R, 0, 0]) swings round onto the evader, its
    body x along the direction of travel; the last row is the catch (the net centre on the evader)."""
    start = (-3.2, -2.9, 0.8)

    def evader(t: float) -> tuple[float, float, float]:
        return (1.8 * math.cos(0.9 * t), 1.8 * math.sin(0.9 * t), 1.2 + 0.45 * t)

    t_end = (n - 1) * dt
    end = evader(t_end)

    def net_centre(i: int) -> tuple[float, ...]:
        u = i / (n - 1)
        s, bulge = u * u * (3 - 2 * u), math.sin(math.pi * u)
        return tuple(a + s * (b - a) + bulge * d for a, b, d in zip(start, end, (1.4, -0.6, 0.6), strict=True))

    rows = []
    for i in range(n):
        t = i * dt
        c, c_prev, c_next = net_centre(i), net_centre(max(i - 1, 0)), net_centre(min(i + 1, n - 1))
        if i == n - 1:
            c_next, c_prev = c, net_centre(i - 1)
        yaw = math.atan2(c_next[1] - c_prev[1], c_next[0] - c_prev[0])
        pitch = -0.25 * math.sin(math.pi * i / (n - 1))
        cy, sy, cp, sp = math.cos(yaw / 2), math.sin(yaw / 2), math.cos(pitch / 2), math.sin(pitch / 2)
        qw, qx, qy, qz = cy * cp, -sy * sp, cy * sp, sy * cp  # yaw about z, then pitch about body y
        body_x = (1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy + qw * qz), 2 * (qx * qz - qw * qy))
        p = [c[k] - NET_RADIUS_SMALL_M * body_x[k] for k in range(3)]
        e = evader(t)
        rows.append({"t": t, "px": p[0], "py": p[1], "pz": p[2], "qw": qw, "qx": qx, "qy": qy, "qz": qz,
                     "ex": e[0], "ey": e[1], "ez": e[2]})
    return rows


def write_csv(path: Path, rows: list[dict[str, float]], drop: str | None = None) -> Path:
    """The sil column layout (extra columns included, in its order); values to 6 decimals so the file is the
    same on every platform."""
    names = ["t"] + [f"{who}_{k}" for who in ("pursuer", "evader") for k in STATE]
    lines = [",".join(n for n in names if n != drop)]
    for r in rows:
        full = {"t": r["t"], "pursuer_px": r["px"], "pursuer_py": r["py"], "pursuer_pz": r["pz"],
                "pursuer_qw": r["qw"], "pursuer_qx": r["qx"], "pursuer_qy": r["qy"], "pursuer_qz": r["qz"],
                "evader_px": r["ex"], "evader_py": r["ey"], "evader_pz": r["ez"], "evader_qw": 1.0}
        lines.append(",".join(f"{full.get(n, 0.0):.6f}" for n in names if n != drop))
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.fixture(scope="module")
def binaries() -> tuple[Path, Path]:
    header = REPO / "build" / "include" / "netcatch_params.h"
    if not header.exists():
        subprocess.run(["make", "-s", "header"], cwd=REPO, check=True)
    return nc_render.build(), nc_render.build(sanitize=True)


@pytest.fixture(scope="module")
def catch_csv(tmp_path_factory) -> Path:
    return write_csv(tmp_path_factory.mktemp("render_csv") / "synthetic_catch.csv", synthetic_catch())


@pytest.fixture(scope="module")
def rendered(binaries, catch_csv, tmp_path_factory) -> dict[str, Path]:
    out = tmp_path_factory.mktemp("render_out") / "catch"
    paths = nc_render.render(catch_csv, out, "small", "catch", *SIZE, binary=binaries[0])
    return dict(zip(nc_render.VIEWS, paths, strict=True))


def pixels(path: Path) -> np.ndarray:
    with Image.open(path) as im:
        return np.asarray(im.convert("RGB"))


def run(exe: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([str(exe), *args], capture_output=True, text=True, env=ENV, timeout=120)


@pytest.mark.parametrize("view", nc_render.VIEWS)
def test_golden(rendered, view):
    new = rendered[view]
    golden = GOLDENS / f"render_catch_{view}.png"
    if os.environ.get("NETCATCH_UPDATE_GOLDENS") == "1":
        shutil.copyfile(new, golden)
        pytest.skip(f"wrote {golden}")
    assert golden.exists(), f"{golden} missing: NETCATCH_UPDATE_GOLDENS=1 pytest tests/test_render.py -k golden"
    got, want = pixels(new), pixels(golden)
    assert got.shape == want.shape, f"{view}: size {got.shape} != golden {want.shape}"
    differ = np.any(got != want, axis=2)
    if differ.any():
        keep = new.with_name(f"render_catch_{view}.new.png")
        shutil.copyfile(new, keep)
        Image.fromarray((differ * 255).astype(np.uint8)).save(new.with_name(f"render_catch_{view}.diff.png"))
        pytest.fail(f"{view}: {int(differ.sum())} of {differ.size} pixels differ from {golden}; new image: {keep} "
                    "(NETCATCH_UPDATE_GOLDENS=1 to accept)")


def test_not_blank_and_both_paths_in_top_view(rendered):
    for view, path in rendered.items():
        px = pixels(path)
        assert px.shape == (SIZE[1], SIZE[0], 3)
        assert len(np.unique(px.reshape(-1, 3), axis=0)) > 50, f"{view}: too few distinct colours"
    top = pixels(rendered["top"]).astype(int)
    plot = top[int(0.15 * SIZE[1]) : int(0.65 * SIZE[1])]  # above the tick labels and the legend
    r, g, b = plot[..., 0], plot[..., 1], plot[..., 2]
    pursuer = (b > r + 80) & (b > g + 30)  # navy -> cyan
    evader = (r > b + 80) & (r > g)  # dark red -> amber
    assert pursuer.sum() > 30, f"pursuer path colour: {pursuer.sum()} pixels"
    assert evader.sum() > 30, f"evader path colour: {evader.sum()} pixels"
    persp = pixels(rendered["perspective"]).astype(int)
    catch = (persp[..., 1] > persp[..., 0] + 60) & (persp[..., 1] > persp[..., 2] + 40)
    assert catch.sum() > 30, "no catch marker / net (green)"


def test_deterministic_bytes(binaries, catch_csv, rendered, tmp_path):
    again = nc_render.render(catch_csv, tmp_path / "again", "small", "catch", *SIZE, binary=binaries[0])
    for view, path in zip(nc_render.VIEWS, again, strict=True):
        assert path.read_bytes() == rendered[view].read_bytes(), view


def test_sanitizer_build(binaries, catch_csv, rendered, tmp_path):
    proc = run(binaries[1], "--outcome", "catch", "--width", str(SIZE[0]), "--height", str(SIZE[1]), "--combined",
               str(catch_csv), str(tmp_path / "san"))
    assert proc.returncode == 0, proc.stderr
    assert "runtime error" not in proc.stderr and "Sanitizer" not in proc.stderr, proc.stderr
    for view in nc_render.VIEWS:  # the same pixels as the -O2 build
        assert np.array_equal(pixels(tmp_path / f"san_{view}.png"), pixels(rendered[view])), view
    combined = pixels(tmp_path / "san.png")
    assert combined.shape == (SIZE[1], 3 * SIZE[0], 3)


def test_sil_csv_and_nan_rows(binaries, tmp_path):
    """A CSV written by netcatch sil's own writer, with non-finite rows (skipped, counted, said)."""
    from netcatch.sim_c.sil import write_trajectories

    rows = synthetic_catch(120)
    traj = np.zeros((len(rows), 42))
    for i, r in enumerate(rows):
        traj[i, [0, 1, 2, 6, 7, 8, 9]] = [r["px"], r["py"], r["pz"], r["qw"], r["qx"], r["qy"], r["qz"]]
        traj[i, [17, 18, 19, 23]] = [r["ex"], r["ey"], r["ez"], 1.0]
    traj[50:53, 1] = np.nan
    traj[60, 6] = np.inf  # pursuer_qw
    (csv,) = write_trajectories(tmp_path, [traj], 0.01)
    proc = run(binaries[1], "--arena", "large", "--outcome", "pursuer_crash", "--width", "200", "--height", "150",
               str(csv), str(tmp_path / "sil"))
    assert proc.returncode == 0, proc.stderr
    assert "skipped 4 of 120 rows" in proc.stderr
    assert all((tmp_path / f"sil_{v}.png").exists() for v in nc_render.VIEWS)


def _bad_inputs(tmp: Path, catch: list[dict[str, float]]) -> dict[str, tuple[list[str], str]]:
    write_csv(tmp / "missing.csv", catch[:5], drop="pursuer_qw")
    (tmp / "empty.csv").write_text("")
    write_csv(tmp / "header_only.csv", [])
    nan_rows = [{**r, "px": math.nan} for r in catch[:5]]
    write_csv(tmp / "all_nan.csv", nan_rows)
    write_csv(tmp / "good.csv", catch[:5])
    lines = (tmp / "good.csv").read_text().splitlines()
    fields = lines[3].split(",")
    fields[1] = "abc"  # pursuer_px on line 4
    (tmp / "bad_number.csv").write_text("\n".join([*lines[:3], ",".join(fields)]) + "\n")
    good = str(tmp / "good.csv")
    return {
        "missing_column": ([str(tmp / "missing.csv")], "missing required column(s): pursuer_qw"),
        "empty_file": ([str(tmp / "empty.csv")], "empty file"),
        "header_only": ([str(tmp / "header_only.csv")], "empty trajectory"),
        "all_nan": ([str(tmp / "all_nan.csv")], "all 5 rows have non-finite values"),
        "bad_number": ([str(tmp / "bad_number.csv")], "line 4, column 'pursuer_px': not a number: 'abc'"),
        "nonexistent": ([str(tmp / "nope.csv")], "cannot open"),
        "bad_option": (["--colour", "red", good], "unknown option '--colour'"),
        "bad_outcome": (["--outcome", "win", good], "--outcome must be"),
        "bad_width": (["--width", "12", good], "--width must be"),
    }


BAD = ("missing_column", "empty_file", "header_only", "all_nan", "bad_number", "nonexistent", "bad_option",
       "bad_outcome", "bad_width")


@pytest.mark.parametrize("case", BAD)
def test_bad_input(binaries, tmp_path, case):
    args, message = _bad_inputs(tmp_path, synthetic_catch(10))[case]
    out = tmp_path / "out"
    out.mkdir()
    proc = run(binaries[1], *args, str(out / "x"))
    assert proc.returncode != 0
    assert message in proc.stderr, proc.stderr
    assert list(out.iterdir()) == [], "output left behind"


def test_wrapper_raises_with_stderr(binaries, tmp_path):
    with pytest.raises(nc_render.RenderError, match="cannot open"):
        nc_render.render(tmp_path / "nope.csv", tmp_path / "x", binary=binaries[0])
    with pytest.raises(nc_render.RenderError, match="outcome must be"):
        nc_render.render(tmp_path / "nope.csv", tmp_path / "x", outcome="win", binary=binaries[0])
    assert not list(tmp_path.glob("x*"))
