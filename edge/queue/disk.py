"""Disk-pressure policy of the queue: evidence goes before records, nothing unsynced is ever deleted.

Order of what gives way when space runs short (the file cap ``max_db_bytes`` = SQLite's max_page_count,
the evidence budget ``evidence_max_bytes``, or the disk itself, SQLITE_FULL):
  1. evidence JPEGs of records every sync target has received (oldest first);
  2. new evidence is not stored (the record is, without it; counted by the caller);
  3. a record that still does not fit stays with the caller (the tracker keeps it in memory, reports
     ``queue_full`` in health and retries); records and unsynced evidence are never deleted to make room.
"""

from __future__ import annotations

import logging
import shutil
import sqlite3
from pathlib import Path

log = logging.getLogger("edge.queue.disk")

# A pothole is synced when no outbox row of it is still waiting for a target.
_SYNCED = (
    "NOT EXISTS (SELECT 1 FROM outbox o WHERE o.pothole_uuid = evidence.pothole_uuid "
    "AND o.state NOT IN ('delivered', 'superseded'))"
)


def is_full_error(exc: BaseException) -> bool:
    """SQLITE_FULL: the disk is full or the database reached max_page_count."""
    if not isinstance(exc, sqlite3.Error):
        return False
    code = getattr(exc, "sqlite_errorcode", None)
    if code is not None:
        return int(code) & 0xFF == sqlite3.SQLITE_FULL
    return "full" in str(exc).lower()


def evidence_bytes(conn: sqlite3.Connection) -> int:
    return int(conn.execute("SELECT coalesce(sum(bytes), 0) FROM evidence").fetchone()[0])


def shed_synced_evidence(conn: sqlite3.Connection, need_bytes: int) -> int:
    """Delete evidence of fully synced records, oldest first, until ``need_bytes`` are freed (in the
    caller's transaction). The bytes freed."""
    rows = conn.execute(f"SELECT id, bytes FROM evidence WHERE {_SYNCED} ORDER BY stamp_ns, id").fetchall()
    freed = 0
    ids: list[int] = []
    for eid, nbytes in rows:
        if freed >= need_bytes:
            break
        ids.append(int(eid))
        freed += int(nbytes)
    if ids:
        conn.executemany("DELETE FROM evidence WHERE id = ?", [(i,) for i in ids])
        log.info("shed evidence rows=%d bytes=%d (records all synced)", len(ids), freed)
    return freed


def room_for_evidence(conn: sqlite3.Connection, nbytes: int, budget_bytes: int) -> bool:
    """Whether ``nbytes`` more evidence fits the budget, shedding synced evidence to make it fit."""
    over = evidence_bytes(conn) + nbytes - budget_bytes
    if over <= 0:
        return True
    return shed_synced_evidence(conn, over) >= over


def free_disk_bytes(path: str | Path) -> int:
    p = Path(path)
    return int(shutil.disk_usage(p.parent if not p.is_dir() else p).free)
