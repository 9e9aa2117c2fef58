"""Betaflight's configuration for the radio path, written through its own CLI and read back.

What the ground station needs Betaflight to be (params.toml [betaflight]): ACTUAL rates with expo 0 and the max
rates the policy commands (so that rc.ActualRates inverts the stick curve exactly), a linear throttle (thr_mid 50,
thr_expo 0), no deadbands, ARM on an AUX switch, airmode, no small-angle arming check (the vehicle spawns level,
but a lab quad is not always), the RX-loss failsafe's stage-1 time and stage-2 procedure, and MSP on the radio
UART. The CLI is entered with '#' on the MSP port; `save` writes eeprom.bin and ends the SITL process, which is then
started again and every setting is read back with `get` (and `aux`, `feature`, `serial`): anything that differs is
refused, naming it. The CLI is left with `exit` (a reboot: the process ends and is started a third time).

    python -m netcatch.groundstation.betaflight.fc_config --workdir DIR   # configure a SITL there, print the read-back
    python -m netcatch.groundstation.betaflight.fc_config --board /dev/ttyACM0   # a board on its USB port
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import time
import typing
from pathlib import Path

from netcatch import params as params_mod
from netcatch.groundstation.betaflight import link as link_mod
from netcatch.groundstation.betaflight import msp, rc, sitl

PROMPT = b"\r\n# "
AXES = ("roll", "pitch", "yaw")
BOX_ARM = 0  # Betaflight's mode id of ARM (fc/rc_modes.h)


class ConfigError(RuntimeError):
    pass


def rates(p: params_mod.Params) -> dict[str, rc.ActualRates]:
    """Each axis's ACTUAL rates from [betaflight] (deg/s in params.toml, tens of deg/s in Betaflight)."""
    b = p.betaflight
    return {axis: rc.ActualRates(round(b.rate_centre_deg_s[k] / 10), round(b.rate_max_deg_s[k] / 10),
                                 b.rate_limit_deg_s[k]) for k, axis in enumerate(AXES)}


def settings(p: params_mod.Params) -> dict[str, str]:
    """`set` name -> value, as Betaflight prints them back."""
    b = p.betaflight
    out = {"rates_type": "ACTUAL", "thr_mid": "50", "thr_expo": "0", "deadband": "0", "yaw_deadband": "0",
           "small_angle": "180", "failsafe_delay": str(round(b.failsafe_delay_s * 10)),
           "failsafe_procedure": "DROP" if b.failsafe_drop else "AUTO-LAND",
           "serial_update_rate_hz": str(b.serial_update_rate_hz)}
    for axis, r in rates(p).items():
        out |= {f"{axis}_rc_rate": str(r.rc_rate), f"{axis}_srate": str(r.srate), f"{axis}_expo": "0",
                f"{axis}_rate_limit": str(r.rate_limit_deg_s)}
        out |= {f"{term}_{axis}": str(value) for term, value in zip("pidf", getattr(b, f"pid_{axis}"), strict=True)}
    out |= {"d_max_roll": str(b.d_max_roll_pitch[0]), "d_max_pitch": str(b.d_max_roll_pitch[1]),
            "pidsum_limit": str(b.pidsum_limit[0]), "pidsum_limit_yaw": str(b.pidsum_limit[1])}
    return out


def serial_line(p: params_mod.Params) -> str:
    """MSP on the radio UART (function 1; Betaflight's default bauds, which the SITL's TCP ports ignore)."""
    return f"serial UART{p.betaflight.radio_uart} 1 115200 57600 0 115200"


def radio_port(p: params_mod.Params) -> int:
    """The SITL's TCP port of the radio UART."""
    return sitl.MSP_PORT - 1 + p.betaflight.radio_uart


def aux_line(p: params_mod.Params) -> str:
    """ARM on AUX(arm_aux_channel) between its two values (Betaflight's steps of 25 us)."""
    lo, hi = p.betaflight.arm_range_us
    return f"aux 0 {BOX_ARM} {p.betaflight.arm_aux_channel - 1} {lo} {hi} 0 0"


class Cli:
    """Betaflight's CLI on an MSP port (a SITL's TCP port or a board's serial device, link.py): '#' enters it; each
    command's output runs to the next prompt."""

    def __init__(self, place: str | int = sitl.MSP_PORT, timeout_s: float = 5.0) -> None:
        self.timeout_s = timeout_s
        self.link = link_mod.open_link(place, timeout_s)
        self.link.send(b"#")
        self._read_to_prompt()

    def close(self) -> None:
        self.link.close()

    def __enter__(self) -> Cli:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _read_to_prompt(self) -> str:
        data, deadline = b"", time.monotonic() + self.timeout_s
        while not data.endswith(PROMPT):
            left = deadline - time.monotonic()
            if left <= 0:
                raise ConfigError(f"no CLI prompt from Betaflight on {self.link.name} in {self.timeout_s:.0f} s "
                                  f"(after {data[-200:]!r})")
            try:
                data += self.link.recv(left)
            except link_mod.LinkError as exc:
                raise ConfigError(f"Betaflight closed its CLI (after {data[-200:]!r})") from exc
        return data[: -len(PROMPT)].decode(errors="replace")

    def command(self, line: str) -> str:
        self.link.send(line.encode() + b"\n")
        out = self._read_to_prompt()
        if "###ERROR" in out:
            raise ConfigError(f"Betaflight refused `{line}`: {out.strip()}")
        return out

    def leave(self, line: str) -> None:
        """`save` (write the configuration and reboot) or `exit` (reboot): on the SITL either ends the process, and
        the connection with it; a board's USB port goes away."""
        self.link.send(line.encode() + b"\n")
        deadline = time.monotonic() + self.timeout_s
        try:
            while time.monotonic() < deadline:
                self.link.recv(0.2)
        except OSError:
            pass


def read_back(outputs: dict[str, str], names: list[str]) -> dict[str, str]:
    """name -> value from the outputs of `get NAME` ("name = value"; `get` matches substrings, so only exact names
    count)."""
    values: dict[str, str] = {}
    for name in names:
        for line in outputs[f"get {name}"].splitlines():
            m = re.match(r"^(\w+) = (.*)$", line.strip())
            if m and m.group(1) == name:
                values[name] = m.group(2).strip()
    return values


def mismatches(p: params_mod.Params, got: dict[str, str], aux: str, features: str, serial: str) -> list[str]:
    """What Betaflight holds that is not what params.toml asks for, one line each."""
    wanted = settings(p)
    bad = [f"{name}: wanted {value}, Betaflight has {got.get(name, 'nothing')}"
           for name, value in wanted.items() if got.get(name) != value]
    uart = f"serial UART{p.betaflight.radio_uart} "
    have = next((line.strip() for line in serial.splitlines() if line.strip().startswith(uart)), "nothing")
    if have != serial_line(p):
        bad.append(f"radio UART: wanted `{serial_line(p)}`, Betaflight has `{have}`")
    if aux_line(p) not in [line.strip() for line in aux.splitlines()]:
        bad.append(f"arming switch: wanted `{aux_line(p)}`, Betaflight has `{aux.strip().splitlines()[0:1]}`")
    enabled = re.search(r"Enabled:(.*)", features)
    if p.betaflight.airmode and (enabled is None or "AIRMODE" not in enabled.group(1).split()):
        bad.append("airmode: wanted the AIRMODE feature on, Betaflight has it off")
    return bad


Session = typing.Callable[[list[str], str], dict[str, str]]


def write_and_read_back(p: params_mod.Params, session: Session) -> dict[str, typing.Any]:
    """Through `session` (CLI lines, then `save` or `exit`, on a Betaflight that restarts after it): write the
    configuration, read it back; ConfigError naming every mismatch."""
    session([f"set {name} = {value}" for name, value in settings(p).items()]
            + [aux_line(p), "feature AIRMODE" if p.betaflight.airmode else "feature -AIRMODE", serial_line(p)], "save")
    names = list(settings(p))
    out = session([f"get {name}" for name in names] + ["aux", "feature", "serial"], "exit")
    got = read_back(out, names)
    bad = mismatches(p, got, out["aux"], out["feature"], out["serial"])
    if bad:
        raise ConfigError("Betaflight's configuration is not what params.toml asks for; not flying:\n  "
                          + "\n  ".join(bad))
    return {"settings": got, "arm_switch": aux_line(p), "radio_uart": serial_line(p), "aux": out["aux"],
            "features": out["feature"], "serial": out["serial"]}


def configure(workdir: Path, p: params_mod.Params, timeout_s: float = 30.0,
              stdout: int | typing.IO | None = subprocess.DEVNULL) -> dict[str, object]:
    """Write the configuration into a SITL in `workdir` (started, saved, which ends it), start it again, read every
    setting back and leave the CLI (`exit` reboots, which ends the SITL too: while a port is in CLI mode Betaflight
    refuses to arm, and closing the connection does not leave it), then start it a third time, and once more should
    its boot grace not end (sitl.start_armable; its output to `stdout`). Returns the read-back (`aux`, `feature` and
    `serial` as printed), the starts thrown away and the running SITL's process; ConfigError on any mismatch."""
    def session(lines: list[str], last: str) -> dict[str, str]:
        """Run CLI lines, then `last` (save or exit: both end the process); each line's output."""
        proc = sitl.start(workdir, timeout_s=timeout_s)
        try:
            with Cli() as cli:
                outputs = {line: cli.command(line) for line in lines}
                cli.leave(last)
            proc.wait(timeout=10)
        except BaseException:
            sitl.stop(proc)
            raise
        return outputs

    result = write_and_read_back(p, session)
    proc, discarded = sitl.start_armable(workdir, stdout=stdout, timeout_s=timeout_s)
    return {**result, "starts_discarded": discarded, "process": proc}


def open_cli(place: str | int, timeout_s: float) -> Cli:
    """The CLI of a board that may be rebooting (its USB port away for a while): tried until `timeout_s`."""
    deadline = time.monotonic() + timeout_s
    while True:
        kind, where, _ = link_mod.parse_place(place)
        try:
            if kind == "serial":
                link_mod.wait_for_device(str(where), max(0.1, deadline - time.monotonic()))
            return Cli(place)
        except (OSError, ConfigError) as exc:
            if time.monotonic() > deadline:
                raise ConfigError(f"Betaflight's CLI on {place} did not answer within {timeout_s:.0f} s: {exc}") \
                    from exc
            time.sleep(0.5)


def configure_board(place: str | int, p: params_mod.Params, reboot_s: float = 20.0) -> dict[str, typing.Any]:
    """`configure` for a board that is not ours to start (a flight controller on a serial device, or a SITL someone
    else runs): the same lines through its CLI at `place` (link.py), waiting up to reboot_s for it to come back
    after `save` and after `exit`, and for MSP to answer again at the end."""
    def session(lines: list[str], last: str) -> dict[str, str]:
        with open_cli(place, reboot_s) as cli:
            outputs = {line: cli.command(line) for line in lines}
            cli.leave(last)
        return outputs

    result = write_and_read_back(p, session)
    try:
        msp.connect(place, reboot_s).close()  # rebooted (`exit` left the CLI) and answering MSP
    except msp.MspError as exc:
        raise ConfigError(str(exc)) from exc
    return result


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m netcatch.groundstation.betaflight.fc_config",
                                 description=__doc__.split("\n\n")[0])
    where = ap.add_mutually_exclusive_group(required=True)
    where.add_argument("--workdir", type=Path, help="configure a SITL started in this working directory (its "
                                                    "eeprom.bin)")
    where.add_argument("--board", help="configure the board at this place: a serial device (/dev/ttyACM0, "
                                       "DEVICE@BAUD) or tcp:PORT; it reboots twice (save, exit)")
    ap.add_argument("--params", help="parameter file (default params.toml)")
    args = ap.parse_args(argv)
    try:
        p = params_mod.load(args.params)
        t0 = time.monotonic()
        if args.board:
            result = configure_board(args.board, p)
        else:
            result = configure(args.workdir, p)
            sitl.stop(result.pop("process"))  # type: ignore[arg-type]
    except (ConfigError, sitl.SitlError, params_mod.ParamsError, OSError, ValueError) as exc:
        print(f"fc_config: {exc}", file=sys.stderr)
        return 1
    print(json.dumps({**result, "seconds": round(time.monotonic() - t0, 1)}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
