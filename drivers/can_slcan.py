"""python-can's slcan bus with a bulk reader that filters frames by id before it builds them.

python-can's ``slcanBus`` reads the serial port one byte per call (a system call and a Python round per byte:
about 1,500 frames/s on a slow computer, less than a loaded 500 kbit/s bus carries). :class:`BulkSlcanBus` keeps
python-can's opening, bitrate and mode commands, sending and shutdown, and replaces the reading: it waits on
the port's descriptor, reads everything waiting in one call, splits the lines, reads each frame's id and, when
``can_filters`` are set, drops a frame that matches none of them before parsing its data or building a
``can.Message`` (counted in :attr:`BulkSlcanBus.filtered`; python-can's semantics: ``id & mask == can_id &
mask``, ``extended`` when given). A line that is not a well-formed frame is counted in
:attr:`BulkSlcanBus.malformed` and skipped (python-can raises on it). Frames are stamped with host wall time as
they are parsed, as python-can's reader does.
"""

from __future__ import annotations

import select
import time
from collections import deque
from typing import Any

import can
from can.exceptions import error_check
from can.interfaces.slcan import slcanBus
from can.util import CAN_FD_DLC

EXTENDED_KEY = 1 << 29  # an extended id's key in the decision cache (a standard id is below 2**11)
MAX_DECISIONS = 4096  # ids whose filter decision is remembered (a vehicle bus carries a few hundred at most)
READ_MAX_BYTES = 1 << 16
MAX_LINE = 256  # the longest slcan line is an extended CAN FD frame: 1 + 8 + 1 + 128 characters

# first character -> (id digits, extended, remote, FD, bitrate switch)
_KINDS: dict[str, tuple[int, bool, bool, bool, bool]] = {
    "t": (3, False, False, False, False),
    "T": (8, True, False, False, False),
    "x": (8, True, False, False, False),  # CANDapter's extended frame
    "r": (3, False, True, False, False),
    "R": (8, True, True, False, False),
    "d": (3, False, False, True, False),
    "D": (8, True, False, True, False),
    "b": (3, False, False, True, True),
    "B": (8, True, False, True, True),
}


class BulkSlcanBus(slcanBus):
    """An slcan adapter on a serial port (``can.interfaces.slcan.slcanBus``'s arguments), read in bulk."""

    def __init__(self, channel: str, **kwargs: Any) -> None:
        self._lines: deque[str] = deque()
        self._tail = ""
        self._filter_list: list[tuple[int, int, bool | None]] | None = None
        self._decisions: dict[int, bool] = {}
        self.filtered = 0  # frames dropped by can_filters before they were built
        self.malformed = 0  # lines that were neither a frame nor a reply
        self.last_malformed = ""
        super().__init__(channel, **kwargs)
        try:
            self._fd: int | None = self.serialPortOrig.fileno()
        except (AttributeError, OSError, ValueError):  # a URL port (socket://, rfc2217://) may have none
            self._fd = None

    # ---- filters ------------------------------------------------------------------------------------------
    def _apply_filters(self, filters: can.typechecking.CanFilters | None) -> None:
        self._decisions = {}
        if not filters:
            self._filter_list = None
            return
        self._filter_list = [(f["can_id"], f["can_mask"], f.get("extended")) for f in filters]

    def _accepts(self, can_id: int, extended: bool) -> bool:
        filters = self._filter_list
        if filters is None:
            return True
        key = can_id | EXTENDED_KEY if extended else can_id
        ok = self._decisions.get(key)
        if ok is None:
            ok = any((ext is None or ext == extended) and (fid ^ can_id) & mask == 0 for fid, mask, ext in filters)
            if len(self._decisions) < MAX_DECISIONS:
                self._decisions[key] = ok
        return ok

    # ---- reading ------------------------------------------------------------------------------------------
    def _fill(self, timeout: float | None) -> bool:
        """Read what the port holds (waiting up to ``timeout`` for the first byte) into lines; False if nothing."""
        port = self.serialPortOrig
        with error_check("Could not read from serial device"):
            waiting = port.in_waiting
            if not waiting:
                if timeout is not None and timeout <= 0:
                    return False
                if self._fd is not None:
                    ready, _, _ = select.select([self._fd], [], [], timeout)
                    if not ready:
                        return False
                    waiting = port.in_waiting or 1
                else:
                    waiting = 1  # the port's own read timeout bounds the wait
            chunk = port.read(min(waiting, READ_MAX_BYTES))
        if not chunk:
            return False
        text = self._tail + chunk.decode("ascii", "replace").replace("\a", "\r")
        lines = text.split("\r")
        self._tail = lines.pop()
        if len(self._tail) > MAX_LINE:  # no terminator in sight: not slcan (wrong baud rate, another device)
            self.malformed += 1
            self.last_malformed = f"{self._tail[:40]!r}...: {len(self._tail)} characters without a CR"
            self._tail = ""
        self._lines.extend(lines)
        return True

    def _read(self, timeout: float | None) -> str | None:
        """The next reply or frame line with its terminator (python-can's contract for its commands)."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while not self._lines:
            remaining = None if deadline is None else deadline - time.monotonic()
            if remaining is not None and remaining <= 0:
                return None
            self._fill(remaining)
        return self._lines.popleft() + "\r"

    def _parse(self, line: str) -> can.Message | None:
        """The frame a line carries, or None for a reply, a filtered frame or a malformed line (counted)."""
        if len(line) > MAX_LINE:
            self.malformed += 1
            self.last_malformed = f"{line[:40]!r}...: {len(line)} characters, longer than any slcan line"
            return None
        kind = _KINDS.get(line[:1])
        if kind is None:
            return None  # "", "z", "Z", version and status replies
        id_len, extended, remote, fd, brs = kind
        try:
            can_id = int(line[1 : 1 + id_len], 16)
            if not self._accepts(can_id, extended):
                self.filtered += 1
                return None
            code = int(line[1 + id_len], 16)
            size = CAN_FD_DLC[code] if fd else code
            if size > (64 if fd else 8):
                raise ValueError(f"length {size}")
            data = None
            if not remote:
                start = 2 + id_len
                hexdata = line[start : start + 2 * size]
                if len(hexdata) != 2 * size:
                    raise ValueError(f"{len(hexdata) // 2} data bytes, length says {size}")
                data = bytearray.fromhex(hexdata)
        except (ValueError, IndexError) as exc:
            self.malformed += 1
            self.last_malformed = f"{line[:40]!r}: {exc}"
            return None
        return can.Message(
            arbitration_id=can_id,
            is_extended_id=extended,
            timestamp=time.time(),
            is_remote_frame=remote,
            is_fd=fd,
            bitrate_switch=brs,
            dlc=size,
            data=data,
        )

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        deadline = None if timeout is None else time.monotonic() + timeout
        queued = getattr(self, "_queue", None)  # frames python-can's own commands set aside (get_version)
        while queued is not None and queued.qsize():
            msg = self._parse(queued.get_nowait().rstrip("\r"))
            if msg is not None:
                return msg, True
        while True:
            lines = self._lines
            while lines:
                msg = self._parse(lines.popleft())
                if msg is not None:
                    return msg, True
            remaining = None if deadline is None else deadline - time.monotonic()
            if remaining is not None and remaining < 0:
                return None, True  # a stream of filtered frames must not hold the caller past its timeout
            if not self._fill(remaining) and remaining is not None:
                return None, True

    def flush(self) -> None:
        self._lines.clear()
        self._tail = ""
        super().flush()
