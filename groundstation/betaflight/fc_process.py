"""The flight controller of a `gs run --fc betaflight-sitl` session: Betaflight's SITL, configured from params.toml
[betaflight] through its CLI and read back (fc_config.configure: a mismatch ends the session before anything
flies), then kept running as this process's child, its output in WORKDIR/sitl.log and its read-back in
WORKDIR/config.json. Its heartbeat says whether the SITL is alive; its exit line has the SITL's CPU time.
"""

from __future__ import annotations

import json
import os
import subprocess
import typing
from pathlib import Path

from netcatch import machine
from netcatch import params as params_mod
from netcatch.groundstation import process
from netcatch.groundstation.betaflight import fc_config, sitl


class BetaflightProcess(process.Process):
    name = "betaflight"
    tick_hz = 10.0

    def __init__(self, args: typing.Any) -> None:
        super().__init__(args.lcm_url)
        p = params_mod.load(args.params)
        workdir = Path(args.workdir)
        workdir.mkdir(parents=True, exist_ok=True)
        self.log = (workdir / "sitl.log").open("w")
        result = fc_config.configure(workdir, p, stdout=self.log)
        self.sitl: subprocess.Popen = result.pop("process")  # type: ignore[assignment]
        tmp = workdir / f".config.json.{os.getpid()}"
        tmp.write_text(json.dumps(result, indent=1))
        tmp.replace(workdir / "config.json")
        self.starts_discarded = result["starts_discarded"]
        # A flight controller runs in real time: the SITL's threads at the world's priority, as the bridge's are
        # (above the ground station's: under load the SITL would otherwise answer the bridge late).
        priority = process.realtime_priority(world=True)  # the airframe's own board: the world, as the bridge is
        self.sitl_priority = priority if priority > 0 and sitl.set_realtime(self.sitl, priority) else 0
        self.cpu_s: float | None = 0.0
        self.detail = f"Betaflight SITL pid {self.sitl.pid}, configured and read back"

    def tick(self, now_s: float) -> None:
        if self.sitl.poll() is not None:
            self.health = process.HEALTH_FAILED
            self.detail = f"the Betaflight SITL exited (status {self.sitl.returncode})"
            return
        self.cpu_s = machine.process_cpu_seconds(self.sitl.pid) or self.cpu_s

    def stats(self) -> dict[str, typing.Any]:
        return {"sitl_pid": self.sitl.pid, "sitl_cpu_s": self.cpu_s, "starts_discarded": self.starts_discarded,
                "sitl_priority": self.sitl_priority,
                "sitl_exit": self.sitl.returncode}


def main(argv: list[str] | None = None) -> int:
    parser = process.base_parser(__doc__.splitlines()[0])
    parser.add_argument("--workdir", required=True, help="the SITL's working directory (eeprom.bin, sitl.log)")
    args = parser.parse_args(argv)
    try:
        proc = BetaflightProcess(args)
    except (fc_config.ConfigError, sitl.SitlError, OSError) as exc:
        print(f"betaflight: {exc}", flush=True)
        return 1
    try:
        return proc.run()
    finally:
        sitl.stop(proc.sitl)
        proc.log.close()


if __name__ == "__main__":
    raise SystemExit(main())
