"""A fake USB-CAN adapter speaking the Lawicel/slcan ASCII protocol on the master side of a pseudo-terminal.

python-can's ``slcan`` interface opened on the slave (through a stable symlink) talks to it as to a CANable or
a Lawicel CANUSB: ``S0``-``S8``/``s`` set the bitrate, ``O`` opens the channel, ``L`` opens it listen-only,
``C`` closes it, ``V``/``N``/``F`` report version, serial number and status flags. Frames go to the host as
``t``/``T``/``r``/``R`` lines (:meth:`FakeSlcanAdapter.inject`) once the channel is open; frames the host sends
are recorded in :attr:`FakeSlcanAdapter.sent` (accepted only when open with ``O``; in listen-only mode or closed
they are refused with BEL and kept in :attr:`FakeSlcanAdapter.refused`). Every command line the host sent is in
:attr:`FakeSlcanAdapter.commands`, so a test can tell ``L`` from ``O``.

The pty pair and its symlink come from tools/pty_link.py. There is no SocketCAN/vcan on the development
machines; this is how tests and ``pothole replay can`` reach
the real driver the way the vehicle would.
"""

from __future__ import annotations

import errno
import logging
import os
import select
import threading
import time

import can

from tools.pty_link import PtyLink

log = logging.getLogger("tools.slcan_adapter")

OK = b"\r"
BEL = b"\a"
_BITRATE_CODES = {
    "0": 10_000,
    "1": 20_000,
    "2": 50_000,
    "3": 100_000,
    "4": 125_000,
    "5": 250_000,
    "6": 500_000,
    "7": 750_000,
    "8": 1_000_000,
    "9": 83_300,
}
HARDWARE_VERSION = "V1013"  # hardware 10, software 13, as `V` answers
SERIAL_NUMBER = "NPE01"


def frame_line(msg: can.Message) -> bytes:
    """The slcan line (with its CR) carrying ``msg`` from the adapter to the host."""
    if msg.is_remote_frame:
        head = f"R{msg.arbitration_id:08X}" if msg.is_extended_id else f"r{msg.arbitration_id:03X}"
        return f"{head}{msg.dlc:d}\r".encode()
    head = f"T{msg.arbitration_id:08X}" if msg.is_extended_id else f"t{msg.arbitration_id:03X}"
    return f"{head}{len(msg.data):d}{bytes(msg.data).hex().upper()}\r".encode()


def parse_frame(line: str) -> can.Message:
    """A host-sent ``t``/``T``/``r``/``R`` command as a Message; ValueError naming what is wrong."""
    kind = line[:1]
    extended = kind in ("T", "R")
    id_len = 8 if extended else 3
    if len(line) < 1 + id_len + 1:
        raise ValueError(f"frame command too short: {line!r}")
    arb = int(line[1 : 1 + id_len], 16)
    dlc = int(line[1 + id_len], 16)
    if dlc > 8:
        raise ValueError(f"DLC {dlc} > 8 in {line!r}")
    remote = kind in ("r", "R")
    data = b"" if remote else bytes.fromhex(line[2 + id_len : 2 + id_len + 2 * dlc])
    if not remote and len(data) != dlc:
        raise ValueError(f"{dlc} data bytes announced, {len(data)} given in {line!r}")
    return can.Message(
        arbitration_id=arb, is_extended_id=extended, is_remote_frame=remote, dlc=dlc, data=data, timestamp=time.time()
    )


class FakeSlcanAdapter:
    """The adapter: a thread answering the host's commands; :meth:`inject` sends frames to the host."""

    def __init__(self, link: str | os.PathLike[str]) -> None:
        self.pty = PtyLink(link)  # raw pty pair, the link pointing at its slave
        os.set_blocking(self.pty.master_fd, False)
        self.link = self.pty.link
        self.commands: list[str] = []
        self.sent: list[can.Message] = []
        self.refused: list[str] = []
        self.bitrate: int | None = None
        self.mode: str = "closed"  # closed | normal | listen_only
        self.injected = 0
        self._lock = threading.Lock()
        self._state = threading.Condition()
        self._stop = threading.Event()
        self._buf = bytearray()
        self._thread = threading.Thread(target=self._serve, name="slcan-adapter", daemon=True)
        self._thread.start()

    # ---- host side ----------------------------------------------------------------------------------------
    def _write(self, data: bytes) -> None:
        """Write all of ``data`` to the master (waits while the pty buffer is full, until closed)."""
        view = memoryview(data)
        with self._lock:
            while view and not self._stop.is_set():
                try:
                    n = os.write(self.pty.master_fd, view)
                    view = view[n:]
                except BlockingIOError:
                    select.select([], [self.pty.master_fd], [], 0.05)
                except OSError as exc:
                    if exc.errno in (errno.EIO, errno.EBADF):
                        return
                    raise

    def _serve(self) -> None:
        fd = self.pty.master_fd
        while not self._stop.is_set():
            try:
                ready, _, _ = select.select([fd], [], [], 0.05)
            except (OSError, ValueError):
                return
            if not ready:
                continue
            try:
                chunk = os.read(fd, 4096)
            except BlockingIOError:
                continue
            except OSError:  # EIO: no process has the slave open right now (we keep it open, so rare)
                time.sleep(0.01)
                continue
            self._buf.extend(chunk)
            while (cut := self._buf.find(b"\r")) >= 0:
                line = self._buf[:cut].decode("ascii", errors="replace")
                del self._buf[: cut + 1]
                self._write(self._answer(line))

    def _set_mode(self, mode: str) -> None:
        with self._state:
            self.mode = mode
            self._state.notify_all()

    def _answer(self, line: str) -> bytes:
        """The adapter's reply to one command line."""
        with self._state:
            self.commands.append(line)
        cmd = line[:1]
        if cmd == "":
            return OK
        if cmd == "S" and len(line) == 2 and line[1] in _BITRATE_CODES and self.mode == "closed":
            self.bitrate = _BITRATE_CODES[line[1]]
            return OK
        if cmd == "s" and self.mode == "closed":
            return OK
        if cmd in ("Y", "y"):  # CAN FD data bitrate (CANable 2): accepted, not used
            return OK
        if cmd == "O":
            self._set_mode("normal")
            return OK
        if cmd == "L":
            self._set_mode("listen_only")
            return OK
        if cmd == "C":
            self._set_mode("closed")
            return OK
        if cmd == "V":
            return HARDWARE_VERSION.encode() + OK
        if cmd == "N":
            return SERIAL_NUMBER.encode() + OK
        if cmd == "F":
            return b"F00" + OK
        if cmd in ("t", "T", "r", "R"):
            if self.mode != "normal":
                self.refused.append(line)
                return BEL
            try:
                msg = parse_frame(line)
            except ValueError as exc:
                log.warning("bad frame from host: %s", exc)
                self.refused.append(line)
                return BEL
            with self._state:
                self.sent.append(msg)
                self._state.notify_all()
            return (b"Z" if cmd in ("T", "R") else b"z") + OK
        self.refused.append(line)
        return BEL

    # ---- bus side -----------------------------------------------------------------------------------------
    @property
    def is_open(self) -> bool:
        return self.mode != "closed"

    def wait_open(self, timeout: float | None = None) -> bool:
        """Wait until the host opened the channel (``O`` or ``L``); False on timeout."""
        with self._state:
            return self._state.wait_for(lambda: self.mode != "closed" or self._stop.is_set(), timeout) and (
                self.mode != "closed"
            )

    def wait_sent(self, n: int, timeout: float) -> bool:
        """Wait until the host has sent at least ``n`` frames."""
        with self._state:
            return self._state.wait_for(lambda: len(self.sent) >= n, timeout)

    def inject(self, msg: can.Message) -> bool:
        """Put ``msg`` on the (fake) bus towards the host; False when the channel is not open (frame lost)."""
        if self.mode == "closed":
            return False
        self._write(frame_line(msg))
        self.injected += 1
        return True

    def inject_many(self, msgs: list[can.Message]) -> int:
        """Inject several frames in one write (fast bulk delivery); the number sent."""
        if self.mode == "closed":
            return 0
        self._write(b"".join(frame_line(m) for m in msgs))
        self.injected += len(msgs)
        return len(msgs)

    def close(self) -> None:
        """Unplug the adapter: the pty goes away (the host's reads fail) and the symlink is removed."""
        self._stop.set()
        with self._state:
            self._state.notify_all()
        self._thread.join(1.0)
        self.pty.remove()

    def __enter__(self) -> FakeSlcanAdapter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
