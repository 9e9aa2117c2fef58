"""What a session needs before it starts: the exports, firmware and binaries (built by make when missing), their
paths, and the episodes' spawns."""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
from pathlib import Path

from netcatch import layout
from netcatch import params as params_mod
from netcatch.groundstation.betaflight import bridge, sitl
from netcatch.layout import REPO, write_atomic
from netcatch.sim_c import sil


class SessionError(RuntimeError):
    """A session that cannot start or did not finish; the message names the problem."""


def prepare(args: argparse.Namespace) -> dict[str, Path]:
    """Build what the session needs (make is a no-op when up to date): the arena's shipped exports, or check the
    export folders given instead, and the firmware with that pursuer built in."""
    paths = prepare_paths(args)

    def check(role: str, directory: Path) -> None:
        try:
            sil.check_export(directory, role, args.arena)
        except sil.SilError as exc:
            raise SessionError(f"--{role}: {exc}") from exc

    shipped = [role for role, is_shipped in (("pursuer", args.pursuer is None), ("evader", args.evader == "learned"))
               if is_shipped]
    if args.pursuer is not None:  # the folders given, before the build, so a wrong one fails at once
        check("pursuer", paths["pursuer"])
    if args.evader not in ("learned", "hover", "apf"):
        check("evader", paths["evader"])
    # The small arena's shipped pursuer is built by `make firmware` (both variants, every target); others below.
    firmware_built = args.pursuer is None and args.arena == "small"
    targets = ["lcm", "groundstation", "sim_c", "firmware" if firmware_built else "can"]
    targets += [str((paths[role] / "nc_model.h").relative_to(REPO)) for role in shipped]
    out = subprocess.run(["make", "-s", *targets], cwd=REPO, capture_output=True, text=True, timeout=1800)
    if out.returncode != 0:
        raise SessionError(f"make {' '.join(targets)} failed:\n{out.stdout[-4000:]}{out.stderr[-4000:]}")
    for role in shipped:  # the arena's own policies, never the other arena's
        check(role, paths[role])
    if not firmware_built:
        out = subprocess.run(["make", "-s", "-C", "firmware", f"MODEL_DIR={paths['pursuer'].resolve()}",
                              f"OUT={paths['firmware'].parents[1].resolve()}", "PARAMS_INCLUDE=../build/include",
                              "host", *(["m4f"] if args.target == "qemu" else [])],
                             cwd=REPO, capture_output=True, text=True, timeout=900)
        if out.returncode != 0:
            raise SessionError(f"building the firmware for {paths['pursuer']} failed:\n{out.stdout}{out.stderr}")
    for name in ("firmware_m4f" if args.target == "qemu" else "firmware", "estimator", "stallmon"):
        if not paths[name].exists():
            raise SessionError(f"{name} binary {paths[name]} missing after the build")
    if args.fc == "betaflight-sitl":
        try:
            sitl.executable()
        except sitl.SitlError as exc:
            raise SessionError(str(exc)) from exc
        if not bridge.LIBRARY.exists():
            raise SessionError(f"{bridge.LIBRARY} missing after the build")
    if args.target == "qemu" and shutil.which("qemu-system-arm") is None:
        raise SessionError("--target qemu needs qemu-system-arm (scripts/bootstrap.sh installs it)")
    return paths


def prepare_paths(args: argparse.Namespace) -> dict[str, Path]:
    """The paths `prepare` built (inside the namespace nothing is rebuilt)."""
    pursuer = (Path(args.pursuer) if args.pursuer else
               layout.export_dir(layout.shipped_export_folder(args.arena, args.variant)))
    evader = (str(layout.export_dir(layout.shipped_export_folder(args.arena, "evader_float")))
              if args.evader == "learned" else args.evader)
    return {"pursuer": pursuer, "firmware": layout.firmware_dir(pursuer.name, "host") / "nc_fc_link",
            "firmware_m4f": layout.firmware_dir(pursuer.name, "m4f") / "nc_fc_link.elf",
            "estimator": layout.BUILD / "groundstation" / "nc_estimator",
            "stallmon": layout.BUILD / "groundstation" / "nc_stallmon",
            "evader": Path(evader)}


def write_spawns(p: params_mod.Params, arena: str, episodes: int, seed: int, path: Path) -> None:
    spawns = sil.spawns(p, arena, episodes, seed)
    write_atomic(path, json.dumps(spawns.tolist()))
