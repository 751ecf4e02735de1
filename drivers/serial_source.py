"""A serial byte source that survives the device going away: any pyserial URL, reopened by its path.

``serial_for_url`` opens /dev/ttyUSB0, a pty path (or a stable symlink to one), socket://host:port,
rfc2217://host:port or loop://. When a read fails (the USB adapter was pulled, the pty's master closed,
the TCP peer left) the port is closed and reopened by the configured URL with exponential backoff up to
``reconnect_max_s``; a symlink is resolved again on each open, so a device that comes back under a new
node behind the same link is found.
"""

from __future__ import annotations

import contextlib
import logging
import time
from typing import Literal

import serial

log = logging.getLogger("drivers.gps.serial")

DeviceState = Literal["closed", "open", "down"]
_READ_CHUNK = 4096


class SerialSource:
    """read() returns the bytes available within ``read_timeout_s`` (b"" when none or while down)."""

    def __init__(self, url: str, baudrate: int, reconnect_max_s: float = 5.0, read_timeout_s: float = 0.05) -> None:
        self.url = url
        self.baudrate = baudrate
        self.reconnect_max_s = reconnect_max_s
        self.read_timeout_s = read_timeout_s
        self.state: DeviceState = "closed"
        self.opens = 0
        self.failures = 0  # reads that failed or opens that did not succeed
        self.last_error = ""
        self._port: serial.SerialBase | None = None
        self._backoff_s = 0.1
        self._next_try = 0.0

    def _open(self) -> bool:
        now = time.monotonic()
        if now < self._next_try:
            return False
        try:
            self._port = serial.serial_for_url(self.url, baudrate=self.baudrate, timeout=self.read_timeout_s)
        except (serial.SerialException, OSError, ValueError) as exc:
            self._fail(f"open {self.url}: {exc}")
            return False
        self.state = "open"
        self.opens += 1
        self._backoff_s = 0.1
        log.info("device open url=%s baud=%d opens=%d", self.url, self.baudrate, self.opens)
        return True

    def _fail(self, message: str) -> None:
        self.failures += 1
        if message != self.last_error or self.state == "open":
            log.warning("device %s", message)
        self.last_error = message
        self.close(state="down")
        self._next_try = time.monotonic() + self._backoff_s
        self._backoff_s = min(self._backoff_s * 2, self.reconnect_max_s)

    def read(self) -> bytes:
        if self._port is None and not self._open():
            time.sleep(min(self.read_timeout_s, max(0.0, self._next_try - time.monotonic())))
            return b""
        assert self._port is not None
        try:
            first = self._port.read(1)  # waits up to read_timeout_s
            if not first:
                return b""
            waiting = self._port.in_waiting
            return first + (self._port.read(min(waiting, _READ_CHUNK)) if waiting else b"")
        except (serial.SerialException, OSError) as exc:
            self._fail(f"read {self.url}: {exc}")
            return b""

    def write(self, data: bytes) -> None:
        if self._port is not None:
            self._port.write(data)

    def close(self, state: DeviceState = "closed") -> None:
        if self._port is not None:
            with contextlib.suppress(serial.SerialException, OSError):
                self._port.close()
        self._port = None
        self.state = state
