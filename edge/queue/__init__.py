"""The local durable queue of pothole records (SQLite, WAL, synchronous=FULL). See docs/queue.md."""

from edge.queue.store import (
    DriveTrack,
    ObservationRow,
    PotholeRecord,
    Provenance,
    Queue,
    QueueError,
    QueueFullError,
    StoredPothole,
    StoreResult,
)

__all__ = [
    "DriveTrack",
    "ObservationRow",
    "PotholeRecord",
    "Provenance",
    "Queue",
    "QueueError",
    "QueueFullError",
    "StoreResult",
    "StoredPothole",
]
