"""Betaflight as a lab's board on a serial device: run inside a private network namespace by tests/test_betaflight.py
(`python tests/betaflight_board.py WORKDIR` prints one JSON line).

The board: Betaflight's SITL whose UART1 (MSP and the CLI) is a pseudo-terminal, /dev/pts/N, as a flight
controller's USB port is /dev/ttyACM0. It reboots as a board does: `save` and `exit` end the SITL, which is started
again, and bytes sent meanwhile are lost. The airframe it flies is the physics bridge's. Everything the ground
station does goes through the device path alone, with the code a lab would run: fc_config.configure_board (written,
saved, read back), then one MSP client on the device for status and RC (radio.connect(DEVICE)): the throttle map,
arming on the AUX switch, a hover on the radio path, and the RX-loss failsafe when the frames stop.
"""

from __future__ import annotations

import json
import os
import select
import socket
import sys
import threading
import time
import tty
from pathlib import Path

from netcatch import params as params_mod
from netcatch.groundstation.betaflight import bridge, fc_config, msp, radio, rc, sitl, step_response


class Board:
    """The SITL behind a pseudo-terminal, restarted whenever it ends (a reboot)."""

    def __init__(self, workdir: Path) -> None:
        self.workdir = workdir
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)  # a serial line: no echo, no line discipline
        self.device = os.ttyname(self.slave)
        self.up = threading.Event()
        self.alive = True
        self.proc = None
        self.starts = 0
        threading.Thread(target=self.run_sitl, daemon=True).start()
        threading.Thread(target=self.forward, daemon=True).start()

    def run_sitl(self) -> None:
        while self.alive:
            try:
                self.proc = sitl.start(self.workdir)
            except sitl.SitlError:
                continue  # a board that did not come up is powered again
            self.starts += 1
            self.up.set()
            self.proc.wait()
            self.up.clear()

    def forward(self) -> None:
        """Bytes between the pseudo-terminal and UART1's TCP port, reconnected after every restart."""
        while self.alive:
            if not self.up.wait(0.1):
                self.drain()
                continue
            try:
                sock = socket.create_connection(("127.0.0.1", sitl.MSP_PORT), timeout=1.0)
            except OSError:
                time.sleep(0.05)
                continue
            with sock:
                while self.alive:
                    ready, _, _ = select.select([self.master, sock], [], [], 0.1)
                    if self.master in ready:
                        sock.sendall(os.read(self.master, 4096))
                    if sock in ready:
                        try:
                            data = sock.recv(4096)
                        except OSError:
                            data = b""
                        if not data:
                            break  # the SITL ended: the board reboots
                        os.write(self.master, data)

    def drain(self) -> None:
        """While the board reboots what is sent to it is lost."""
        while select.select([self.master], [], [], 0)[0]:
            os.read(self.master, 4096)

    def power_cycle(self) -> None:
        if self.proc is not None:
            self.up.clear()
            sitl.stop(self.proc)

    def close(self) -> None:
        self.alive = False
        if self.proc is not None:
            sitl.stop(self.proc)


def main() -> int:
    p = params_mod.load()
    g = p.sim.gravity_m_s2
    # In real time, as in a session (the test machine is loaded by other tests): this process at SCHED_FIFO 20 when
    # permitted, and so every thread it starts (the forwarder, the bridge's) and every SITL it starts (a child
    # inherits its parent's policy)
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(20))
        realtime = True
    except OSError:
        realtime = False
    board = Board(Path(sys.argv[1]))
    out: dict[str, object] = {"device": board.device, "realtime": realtime}
    try:
        board.up.wait(30)
        t0 = time.monotonic()
        configured = fc_config.configure_board(board.device, p)
        out["configure_s"] = round(time.monotonic() - t0, 1)
        out["settings"] = configured["settings"]
        out["starts_after_configure"] = board.starts
        # Betaflight 4.6's boot-grace race (sitl.start_armable) is a power cycle, before the airframe is connected (a
        # SITL that gets state packets while it starts can crash)
        out["stage"] = "boot grace"
        port = radio.connect(board.device, 20.0)
        port.set_clock()
        clock0 = port.clock_s()
        while "BOOTGRACE" in port.status().arming_disabled_by:
            if port.clock_s() - clock0 > sitl.BOOT_GRACE_S + 1.5:
                port.close()
                board.power_cycle()
                out["power_cycles"] = int(out.get("power_cycles", 0)) + 1  # type: ignore[call-overload]
                port = radio.connect(board.device, 30.0)
                port.set_clock()
                clock0 = port.clock_s()
            time.sleep(0.05)
        with bridge.Bridge([0.0, 0.0, step_response.HOVER_Z_M, 0.0], p.betaflight.bridge_reply_timeout_s,
                           p.betaflight.bridge_max_behind_s) as b:
            b.start()
            out["stage"] = "throttle map"
            throttle = radio.identify_throttle(p, port, port)  # the emulated board has no propellers
            enc = radio.encoder(p, throttle)
            out["hover_channel"] = throttle.hover_channel(g)

            last_sent = [0.0]

            def send(command: list[float], switch: bool) -> None:
                port.set_raw_rc(rc.raw_rc_payload(enc.channels(command, switch)))
                last_sent[0] = time.monotonic()

            out["stage"] = "arming"
            deadline, armed = time.monotonic() + 5.0, False
            while time.monotonic() < deadline and not armed:  # the switch high, throttle low, until it arms
                for _ in range(10):
                    channels = enc.channels([0.0, 0.0, 0.0, 0.0], True)
                    port.set_raw_rc(rc.raw_rc_payload(channels))
                    time.sleep(0.01)
                st = port.status()
                armed = st.armed
            out["armed"], out["arming_disabled_by"] = armed, st.arming_disabled_by
            out["stage"] = "hover"
            b.fly()
            heights, t_fly = [], time.monotonic()
            while time.monotonic() - t_fly < 3.0:  # hover on the radio path, 100 Hz, status every 10th frame
                for _ in range(10):
                    send(step_response.level_and_hold(b.read(), g), True)
                    heights.append(float(b.state[2]))
                    time.sleep(0.01)
                st = port.status()
            out["armed_while_flying"] = st.armed
            out["height_m"] = {"min": min(heights[-100:]), "max": max(heights[-100:])}  # the last second
            out["bridge"] = b.stats.as_dict()
            out["stage"] = "failsafe"
            quiet, failsafe = last_sent[0], []  # the radio stops (from its last frame): Betaflight's RX-loss failsafe
            while time.monotonic() - quiet < 3.0:
                armed_now = port.status().armed
                b.read()
                failsafe.append([round(time.monotonic() - quiet, 3), armed_now, max(b.motor_output.tolist())])
                time.sleep(0.02)
            out["failsafe"] = failsafe
            out["acks"] = port.acks
            port.close()
    except (fc_config.ConfigError, radio.RadioError, msp.MspError, sitl.SitlError, OSError) as exc:
        out["error"] = f"{type(exc).__name__}: {exc} (at: {out.get('stage')})"
    finally:
        board.close()
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
