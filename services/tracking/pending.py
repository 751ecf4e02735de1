"""Writes waiting for the queue: a write that fails (queue full, a database error) is kept in memory and retried.

Each write is a callable that does it; the tracker goes on tracking while the queue is unwritable, and says so
(``full`` until every waiting write is stored: the engine makes health ``degraded``/"queue full" meanwhile).
Retries go in order, one pass every ``RETRY_S`` of host monotonic time (a retry is about the disk, not the
drive's data time), stopping at the first that fails again so that writes reach the queue in the order they
were made.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass

from edge.health import HealthTracker
from edge.queue import QueueError, QueueFullError

log = logging.getLogger("services.tracker")

RETRY_S = 2.0


@dataclass
class PendingWrite:
    """One write to the queue: what it is (for the log) and the callable that does it."""

    describe: str
    attempt: Callable[[], None]
    last_try_mono: float = 0.0


class PendingWrites:
    """The writes not stored yet, oldest first."""

    def __init__(self, health: HealthTracker) -> None:
        self.health = health
        self.waiting: list[PendingWrite] = []
        self.full = False  # a write was refused as queue full and is still waiting

    def __len__(self) -> int:
        return len(self.waiting)

    def submit(self, describe: str, attempt: Callable[[], None]) -> None:
        """Write now; kept for a retry when it fails."""
        w = PendingWrite(describe, attempt)
        if not self._run(w):
            self.waiting.append(w)

    def retry(self) -> None:
        """Try the waiting writes whose last try is RETRY_S old, in order, until one fails again."""
        if not self.waiting:
            return
        now = time.monotonic()
        still: list[PendingWrite] = []
        for w in self.waiting:
            if still or now - w.last_try_mono < RETRY_S or not self._run(w):
                still.append(w)
        self.waiting = still
        if not still:
            self.full = False
            log.info("queue writable again: every waiting write stored")

    def retry_now(self) -> None:
        """Try every waiting write once more whatever its last try (at stop)."""
        for w in self.waiting:
            w.last_try_mono = 0.0
        self.retry()

    def _run(self, w: PendingWrite) -> bool:
        w.last_try_mono = time.monotonic()
        try:
            w.attempt()
            return True
        except QueueFullError as exc:
            self.health.error("queue_full", f"{w.describe} kept in memory, will retry: {exc}")
            self.full = True
            log.error(
                "queue full: %s kept in memory (%d waiting), retrying every %.0f s: %s",
                w.describe,
                len(self.waiting) + 1,
                RETRY_S,
                exc,
            )
        except QueueError as exc:
            self.health.error("queue", f"{w.describe}: {exc}")
            log.error("queue write failed: %s kept in memory: %s", w.describe, exc)
        return False
