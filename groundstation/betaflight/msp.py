"""MSP v1, the MultiWii Serial Protocol Betaflight's configurator speaks (on the SITL: TCP 5761, its UART1; on a
board: its USB port or a UART, link.py).

A frame is `$M<` (request) or `$M>` (reply) or `$M!` (the command is not supported), then the payload size (u8),
the command (u8), the payload, and the XOR of size, command and payload. Only what the ground station uses is
here; the command numbers are Betaflight's (src/main/msp/msp_protocol.h).
"""

from __future__ import annotations

import calendar
import dataclasses
import struct
import threading
import time

from netcatch.groundstation.betaflight import link as link_mod

MSP_API_VERSION = 1
MSP_FC_VARIANT = 2
MSP_FC_VERSION = 3
MSP_RAW_IMU = 102
MSP_MOTOR = 104
MSP_ATTITUDE = 108
MSP_STATUS_EX = 150
MSP_SET_RTC = 246
MSP_RTC = 247
CLOCK_EPOCH_S = 1767225600  # 2026-01-01: Betaflight takes a date from 2000 on
MSP_SET_RAW_RC = 200

# Betaflight's arming-disable flags, bit by bit (fc/runtime_config.c armingDisableFlagNames).
ARMING_DISABLE_FLAGS = ("NOGYRO", "FAILSAFE", "RXLOSS", "NOT_DISARMED", "BOXFAILSAFE", "RUNAWAY", "CRASH", "THROTTLE",
                        "ANGLE", "BOOTGRACE", "NOPREARM", "LOAD", "CALIB", "CLI", "CMS", "BST", "MSP", "PARALYZE",
                        "GPS", "RESCUE_SW", "DSHOT_TELEM", "REBOOT_REQD", "DSHOT_BBANG", "NO_ACC_CAL", "MOTOR_PROTO",
                        "FLIP_SWITCH", "ALT_HOLD_SW", "POS_HOLD_SW", "ARM_SWITCH")

_PREAMBLE = b"$M"
_REQUEST, _REPLY, _ERROR = ord("<"), ord(">"), ord("!")


class MspError(RuntimeError):
    """No valid reply: a timeout, a closed connection, or `$M!` (the command is not supported)."""


def encode(command: int, payload: bytes = b"", direction: int = _REQUEST) -> bytes:
    """One MSP v1 frame; `payload` of at most 255 bytes."""
    if not 0 <= command <= 255 or len(payload) > 255:
        raise ValueError(f"MSP v1 carries commands 0-255 and payloads up to 255 bytes (got {command}, {len(payload)})")
    checksum = len(payload) ^ command
    for b in payload:
        checksum ^= b
    return _PREAMBLE + bytes((direction, len(payload), command)) + payload + bytes((checksum,))


@dataclasses.dataclass
class Frame:
    direction: int  # ord('<'), ord('>') or ord('!')
    command: int
    payload: bytes


class Parser:
    """Bytes in, whole frames out; a frame with a bad checksum is counted and dropped, and the parser looks for
    the next `$M`."""

    def __init__(self) -> None:
        self._buffer = bytearray()
        self.bad_checksums = 0
        self.skipped_bytes = 0

    def feed(self, data: bytes) -> list[Frame]:
        self._buffer += data
        frames = []
        while True:
            start = self._buffer.find(_PREAMBLE)
            if start < 0:
                keep = 1 if self._buffer.endswith(b"$") else 0
                self.skipped_bytes += len(self._buffer) - keep
                del self._buffer[:len(self._buffer) - keep]
                return frames
            self.skipped_bytes += start
            del self._buffer[:start]
            if len(self._buffer) < 5:
                return frames
            direction, size, command = self._buffer[2], self._buffer[3], self._buffer[4]
            if direction not in (_REQUEST, _REPLY, _ERROR):
                self.skipped_bytes += 1
                del self._buffer[:1]
                continue
            if len(self._buffer) < 6 + size:
                return frames
            payload = bytes(self._buffer[5:5 + size])
            checksum = size ^ command
            for b in payload:
                checksum ^= b
            if checksum != self._buffer[5 + size]:
                self.bad_checksums += 1
                del self._buffer[:1]
                continue
            del self._buffer[:6 + size]
            frames.append(Frame(direction, command, payload))


class MspClient:
    """Requests and their replies, one at a time, over a link (a SITL's TCP port or a serial device: link.py)."""

    def __init__(self, host: str | None = None, port: int | None = None, timeout_s: float = 2.0,
                 link: link_mod.Link | None = None) -> None:
        if link is None:
            if port is None:
                raise ValueError("MspClient needs a port or a link")
            link = link_mod.TcpLink(port, host or "127.0.0.1", timeout_s)
        self.link = link
        self._lock = threading.Lock()  # one port may carry a transmitter's frames and status requests (a board's USB)
        self._parser = Parser()
        self._pending: list[Frame] = []
        self.timeout_s = timeout_s
        self.acks = 0  # MSP_SET_RAW_RC frames Betaflight acknowledged

    def close(self) -> None:
        self.link.close()

    def __enter__(self) -> MspClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def request(self, command: int, payload: bytes = b"") -> bytes:
        """The reply's payload to `command`; MspError on `$M!`, a timeout or a closed connection."""
        with self._lock:
            return self._request(command, payload)

    def _request(self, command: int, payload: bytes) -> bytes:
        self._pending.clear()  # one request at a time: whatever is left answered an earlier one that timed out
        self.link.send(encode(command, payload))
        deadline = time.monotonic() + self.timeout_s
        while True:
            for frame in self._pending:
                if frame.command == command and frame.direction in (_REPLY, _ERROR):
                    self._pending.remove(frame)
                    if frame.direction == _ERROR:
                        raise MspError(f"MSP command {command} is not supported")
                    return frame.payload
            left = deadline - time.monotonic()
            if left <= 0:
                raise MspError(f"no reply to MSP command {command} within {self.timeout_s} s")
            try:
                data = self.link.recv(left)
            except link_mod.LinkError as exc:
                raise MspError(f"the MSP connection was closed ({exc})") from exc
            self._take(self._parser.feed(data))

    def _take(self, frames: list[Frame]) -> None:
        """Replies kept for `request`; the acknowledgements of RC frames (a board's one port carries both) counted."""
        for frame in frames:
            if frame.command == MSP_SET_RAW_RC:
                self.acks += 1
            else:
                self._pending.append(frame)

    def api_version(self) -> tuple[int, int, int]:
        """(MSP protocol version, API major, API minor)."""
        protocol, major, minor = struct.unpack_from("<BBB", self.request(MSP_API_VERSION))
        return protocol, major, minor

    def fc_variant(self) -> str:
        return self.request(MSP_FC_VARIANT)[:4].decode("ascii", "replace")

    def fc_version(self) -> str:
        return "{}.{}.{}".format(*struct.unpack_from("<BBB", self.request(MSP_FC_VERSION)))

    def status(self) -> Status:
        """MSP_STATUS_EX: the PID loop's period, whether ARM is on, the arming-disable flags by name."""
        data = self.request(MSP_STATUS_EX)
        cycle_us, _, _, modes = struct.unpack_from("<HHHI", data)
        extra = data[15] & 0x0F  # flight-mode flag bytes beyond the first 32 bits
        count = data[16 + extra]
        (flags,) = struct.unpack_from("<I", data, 17 + extra)
        names = [ARMING_DISABLE_FLAGS[k] if k < len(ARMING_DISABLE_FLAGS) else f"bit{k}"
                 for k in range(min(count, 32)) if flags >> k & 1]
        return Status(cycle_us, bool(modes & 1), names)

    def attitude_deg(self) -> tuple[float, float, float]:
        """MSP_ATTITUDE: Betaflight's roll, pitch (0.1 deg) and heading (deg)."""
        roll, pitch, yaw = struct.unpack_from("<hhh", self.request(MSP_ATTITUDE))
        return roll / 10.0, pitch / 10.0, float(yaw)

    def raw_imu(self) -> tuple[tuple[int, int, int], tuple[int, int, int]]:
        """MSP_RAW_IMU: the accelerometer (Betaflight's units, 1 g = acc_1G) and the gyro (deg/s), its axes."""
        values = struct.unpack_from("<6h", self.request(MSP_RAW_IMU))
        return (values[0], values[1], values[2]), (values[3], values[4], values[5])

    def motors(self) -> tuple[int, ...]:
        """MSP_MOTOR: the first four motor outputs in Betaflight's own units and motor order (1..4)."""
        return struct.unpack_from("<4H", self.request(MSP_MOTOR))

    def set_clock(self, seconds: int = CLOCK_EPOCH_S) -> None:
        """MSP_SET_RTC: Betaflight's real-time clock (seconds since 1970), which it then runs on its own millis()."""
        self.request(MSP_SET_RTC, struct.pack("<IH", seconds, 0))

    def clock_s(self) -> float:
        """MSP_RTC in seconds since 1970: Betaflight's time, to compare its clock's rate with ours (MspError while
        the clock is not set)."""
        data = self.request(MSP_RTC)
        if len(data) < 9:
            raise MspError("Betaflight's clock is not set (MSP_RTC is empty)")
        year, month, day, hours, minutes, seconds, millis = struct.unpack_from("<HBBBBBH", data)
        return calendar.timegm((year, month, day, hours, minutes, seconds)) + millis / 1000.0

    def set_raw_rc(self, payload: bytes) -> None:
        """MSP_SET_RAW_RC with a payload from rc.raw_rc_payload, as a transmitter sends: without waiting for
        Betaflight's acknowledgement (an empty reply, which arrives when its serial task next runs); the
        acknowledgements that have come meanwhile are counted."""
        with self._lock:
            self.link.send(encode(MSP_SET_RAW_RC, payload))
            self._take(self._parser.feed(self.link.recv_now()))


def connect(place: str | int, timeout_s: float) -> MspClient:
    """An MSP client at a place (link.py: a TCP port, or a serial device that may be rebooting) once Betaflight
    answers on it, tried until `timeout_s`; MspError naming the last failure."""
    deadline = time.monotonic() + timeout_s
    while True:
        client = None
        try:
            client = MspClient(link=link_mod.open_link(place, 1.0), timeout_s=1.0)
            client.api_version()
            return client
        except (OSError, MspError) as exc:
            if client is not None:
                client.close()
            if time.monotonic() > deadline:
                raise MspError(f"Betaflight did not answer MSP on {place} in {timeout_s:.0f} s: {exc}") from exc
            time.sleep(0.2)


@dataclasses.dataclass(frozen=True)
class Status:
    cycle_us: int
    armed: bool
    arming_disabled_by: list[str]
