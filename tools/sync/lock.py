"""One sync at a time per (queue, target): an flock'ed file beside the queue.

The kernel drops the lock when its holder dies (SIGKILL included), so whoever holds it knows that every
lease still recorded for the target belongs to a dead sync and may reclaim it at once (claim.recover)
instead of waiting for the lease to expire.
"""

from __future__ import annotations

import fcntl
import hashlib
import os
from pathlib import Path


class LockBusyError(RuntimeError):
    """Another sync of this queue to this target is running."""


def lock_path(queue_path: Path, target: str) -> Path:
    digest = hashlib.sha256(target.encode()).hexdigest()[:16]
    return queue_path.with_name(f"{queue_path.name}.sync-{digest}.lock")


class TargetLock:
    def __init__(self, queue_path: Path, target: str) -> None:
        self.path = lock_path(queue_path, target)
        self.target = target
        self.fd: int | None = None

    def acquire(self) -> TargetLock:
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o600)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise LockBusyError(
                f"another sync of {self.path.name.split('.sync-')[0]} to {self.target} is running"
            ) from None
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()} {self.target}\n".encode())
        self.fd = fd
        return self

    def release(self) -> None:
        if self.fd is not None:
            fcntl.flock(self.fd, fcntl.LOCK_UN)
            os.close(self.fd)
            self.fd = None

    def __enter__(self) -> TargetLock:
        return self.acquire()

    def __exit__(self, *exc: object) -> None:
        self.release()
