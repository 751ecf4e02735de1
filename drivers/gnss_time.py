"""The host clock against GNSS time: offset, jitter, PPS state, as a TimeStatus.

offset = host wall clock at receipt of the sentence that carried the epoch's time minus that UTC time
(positive: the host is ahead, or the serial line is slow; a 1 Hz receiver sends RMC some tens of ms after
the epoch). jitter = the standard deviation of the last ``window`` offsets. synced: at least
``min_samples`` offsets, the latest within ``sync_limit_ns`` of zero.

PPS: with a PPS source configured (/dev/ppsN), its assert timestamps are read from Linux sysfs
(/sys/class/pps/ppsN/assert, "sec.nsec#sequence"); the path may also name such a file directly (tests).
locked: the sequence advanced within the last 2 s; searching: the device exists but no pulse came;
absent: no such device; error: unreadable.
"""

from __future__ import annotations

import math
import time
from collections import deque
from pathlib import Path

from edge.messages.sensors import PpsState

SYNC_LIMIT_NS = 250_000_000
PPS_STALE_S = 2.0


class ClockTracker:
    def __init__(self, window: int = 16, min_samples: int = 3, sync_limit_ns: int = SYNC_LIMIT_NS) -> None:
        self._offsets: deque[int] = deque(maxlen=window)
        self.min_samples = min_samples
        self.sync_limit_ns = sync_limit_ns

    def update(self, host_wall_ns: int, gnss_utc_ns: int) -> None:
        self._offsets.append(host_wall_ns - gnss_utc_ns)

    @property
    def offset_ns(self) -> int:
        return self._offsets[-1] if self._offsets else 0

    @property
    def jitter_ns(self) -> int:
        n = len(self._offsets)
        if n < 2:
            return 0
        mean = sum(self._offsets) / n
        return int(math.sqrt(sum((o - mean) ** 2 for o in self._offsets) / (n - 1)))

    @property
    def synced(self) -> bool:
        return len(self._offsets) >= self.min_samples and abs(self.offset_ns) <= self.sync_limit_ns

    def reset(self) -> None:
        self._offsets.clear()


def pps_assert_path(source: str) -> Path:
    """/dev/pps0 -> /sys/class/pps/pps0/assert; anything else is taken as the assert file itself."""
    p = Path(source)
    if str(p.parent) == "/dev" and p.name.startswith("pps"):
        return Path("/sys/class/pps") / p.name / "assert"
    return p


class PpsMonitor:
    def __init__(self, source: str) -> None:
        self.source = source
        self.path = pps_assert_path(source) if source else None
        self._seq: int | None = None
        self._seq_changed = 0.0
        self.last_error = ""

    def state(self, now_mono: float | None = None) -> PpsState:
        if self.path is None:
            return "not_configured"
        now = time.monotonic() if now_mono is None else now_mono
        try:
            text = self.path.read_text().strip()
        except FileNotFoundError:
            return "absent"
        except OSError as exc:
            self.last_error = f"{self.path}: {exc}"
            return "error"
        try:
            seq = int(text.rsplit("#", 1)[1]) if "#" in text else 0
        except ValueError:
            self.last_error = f"{self.path}: unreadable assert {text[:40]!r}"
            return "error"
        if seq != self._seq:
            if self._seq is not None:
                self._seq_changed = now
            self._seq = seq
        return "locked" if self._seq_changed and now - self._seq_changed <= PPS_STALE_S else "searching"
