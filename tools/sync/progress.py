"""Progress of a sync: a bar on stderr when stderr is a terminal, otherwise a log line every few seconds
(and always one at the end), so a journal is not flooded with carriage returns."""

from __future__ import annotations

import logging
import sys
import time
from typing import TextIO

log = logging.getLogger("tools.sync")


class Progress:
    def __init__(
        self, label: str, total: int, *, stream: TextIO | None = None, interval_s: float = 5.0, width: int = 30
    ) -> None:
        self.label = label
        self.total = total
        self.done = 0
        self.stream = stream if stream is not None else sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.interval_s = interval_s
        self.width = width
        self.t0 = time.monotonic()
        self.last = self.t0

    def rate(self) -> float:
        dt = time.monotonic() - self.t0
        return self.done / dt if dt > 0 else 0.0

    def bar(self) -> str:
        frac = min(1.0, self.done / self.total) if self.total else 1.0
        fill = round(frac * self.width)
        return (
            f"\r{self.label} [{'#' * fill}{'-' * (self.width - fill)}] {self.done}/{self.total} "
            f"{frac * 100:5.1f}% {self.rate():.0f}/s"
        )

    def advance(self, n: int) -> None:
        self.done += n
        now = time.monotonic()
        if self.tty:
            self.stream.write(self.bar())
            self.stream.flush()
        elif now - self.last >= self.interval_s:
            log.info("%s: %d/%d sent (%.0f/s)", self.label, self.done, self.total, self.rate())
            self.last = now

    def finish(self) -> None:
        if self.tty:
            self.stream.write(self.bar() + "\n")
            self.stream.flush()
        log.info("%s: %d sent in %.1f s (%.0f/s)", self.label, self.done, time.monotonic() - self.t0, self.rate())
