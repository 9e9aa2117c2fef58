"""The byte stream to a Betaflight board: a SITL's UART on TCP, or a serial device (a flight controller's USB port,
a USB-serial adapter on a receiver UART) through pyserial. MSP (msp.py) and the CLI (fc_config.py) speak over either.

A place is `tcp:PORT` (on 127.0.0.1, the SITL's UARTn is TCP 5760 + n), a bare port number, or a device path
(`/dev/ttyACM0`, `/dev/serial/by-id/...`; `DEVICE@BAUD` for a UART, default 115200: a USB port ignores it).
"""

from __future__ import annotations

import os
import socket
import time
import typing

import serial  # pyserial

DEFAULT_BAUD = 115200


class LinkError(OSError):
    """The link could not be opened, or it closed."""


class Link(typing.Protocol):
    name: str

    def send(self, data: bytes) -> None: ...

    def recv(self, timeout_s: float) -> bytes:
        """What arrived within timeout_s (b"" when nothing did); LinkError once the other end has gone."""
        ...

    def recv_now(self) -> bytes:
        """What has arrived already, without waiting."""
        ...

    def close(self) -> None: ...


class TcpLink:
    def __init__(self, port: int, host: str = "127.0.0.1", timeout_s: float = 2.0) -> None:
        self.name = f"TCP {port}"
        self._timeout_s = timeout_s
        self._sock = socket.create_connection((host, port), timeout=timeout_s)
        self._sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)

    def send(self, data: bytes) -> None:
        self._sock.sendall(data)

    def recv(self, timeout_s: float) -> bytes:
        self._sock.settimeout(max(timeout_s, 1e-4))
        try:
            data = self._sock.recv(4096)
        except TimeoutError:
            return b""
        if not data:
            raise LinkError(f"{self.name}: the connection was closed")
        return data

    def recv_now(self) -> bytes:
        self._sock.setblocking(False)
        chunks = []
        try:
            while data := self._sock.recv(4096):
                chunks.append(data)
        except BlockingIOError:
            pass
        finally:
            self._sock.settimeout(self._timeout_s)  # sends block again (with a timeout)
        return b"".join(chunks)

    def close(self) -> None:
        self._sock.close()


class SerialLink:
    def __init__(self, device: str, baud: int = DEFAULT_BAUD) -> None:
        self.name = device
        try:
            self._port = serial.Serial(device, baud, timeout=0.1, write_timeout=1.0, exclusive=True)
        except (serial.SerialException, ValueError) as exc:
            raise LinkError(f"{device}: {exc}") from exc
        self._error = serial.SerialException

    def send(self, data: bytes) -> None:
        try:
            self._port.write(data)
        except self._error as exc:
            raise LinkError(f"{self.name}: {exc}") from exc

    def recv(self, timeout_s: float) -> bytes:
        try:
            self._port.timeout = max(timeout_s, 1e-4)
            first = self._port.read(1)
            return first + self._port.read(self._port.in_waiting) if first else b""
        except self._error as exc:  # a board that rebooted or was unplugged
            raise LinkError(f"{self.name}: {exc}") from exc

    def recv_now(self) -> bytes:
        try:
            return self._port.read(self._port.in_waiting) if self._port.in_waiting else b""
        except self._error as exc:
            raise LinkError(f"{self.name}: {exc}") from exc

    def close(self) -> None:
        self._port.close()


def parse_place(place: str | int) -> tuple[str, int | str, int]:
    """("tcp", port, 0) or ("serial", device, baud) of a place; ValueError naming what is wrong."""
    if isinstance(place, int):
        return "tcp", place, 0
    text = place.strip()
    if text.startswith("tcp:") or text.isdigit():
        number = text.removeprefix("tcp:")
        if not number.isdigit() or not 0 < int(number) < 65536:
            raise ValueError(f"{place!r}: a TCP place is tcp:PORT with PORT 1-65535")
        return "tcp", int(number), 0
    device, _, baud = text.partition("@")
    if not device.startswith("/"):
        raise ValueError(f"{place!r}: a serial device is an absolute path (/dev/ttyACM0), or tcp:PORT for a SITL")
    if baud and (not baud.isdigit() or int(baud) < 1200):
        raise ValueError(f"{place!r}: DEVICE@BAUD takes a baud rate of 1200 or more")
    return "serial", device, int(baud) if baud else DEFAULT_BAUD


def open_link(place: str | int, timeout_s: float = 2.0) -> Link:
    """The link to a place (parse_place); LinkError (an OSError) when it does not open."""
    kind, where, baud = parse_place(place)
    if kind == "tcp":
        assert isinstance(where, int)
        return TcpLink(where, timeout_s=timeout_s)
    assert isinstance(where, str)
    return SerialLink(where, baud)


def wait_for_device(device: str, timeout_s: float) -> None:
    """A rebooting board's USB port goes away and comes back: wait until the path exists again."""
    deadline = time.monotonic() + timeout_s
    while not os.path.exists(device):
        if time.monotonic() > deadline:
            raise LinkError(f"{device} does not exist (waited {timeout_s:.0f} s for it to appear)")
        time.sleep(0.1)
