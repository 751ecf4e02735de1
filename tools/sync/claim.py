"""Outbox claims for one sync target: lease a batch, then mark it delivered or failed; jittered backoff.

The protocol of docs/queue.md, for both delivery tables (``outbox`` of pothole revisions and
``drive_track_outbox`` of drive tracks). Every change is one ``BEGIN IMMEDIATE ... COMMIT`` on the queue, so
the tracker (the queue's one writer of records) and a sync never see half a claim.

* enrol: a target the tracker does not write rows for (an ad-hoc ``--to``) gets a ``pending`` row for the
  current revision of each pothole (and each drive track) it has not got yet; older ``pending``/``failed``
  rows of that target become ``superseded``, as the tracker does.
* claim: ``pending`` rows, and ``leased``/``failed`` rows whose ``lease_until_ns`` (for a failed row: the time
  it may be retried) has passed -> ``leased`` until now + lease, ``attempts`` + 1.
* delivered: ``delivered``, ``delivered_at_ns``, error cleared. failed: ``failed``, ``last_error``, retry time.
* recover: run by a sync that holds the target's lock file (tools/sync/lock.py): any lease still held for
  this target belongs to a sync that died, and any failed row may be retried now.
"""

from __future__ import annotations

import random
import sqlite3
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, TypeVar

T = TypeVar("T")


@dataclass(frozen=True)
class OutboxTable:
    table: str
    keys: tuple[str, ...]
    order: str


REPORTS = OutboxTable("outbox", ("pothole_uuid", "revision"), "created_ns, pothole_uuid, revision")
TRACKS = OutboxTable("drive_track_outbox", ("track_id",), "track_id")

_CLAIMABLE = "(state = 'pending' OR (state IN ('leased', 'failed') AND coalesce(lease_until_ns, 0) < :now))"


def _immediate(conn: sqlite3.Connection, fn: Callable[[], T]) -> T:
    conn.execute("BEGIN IMMEDIATE")
    try:
        result = fn()
        conn.execute("COMMIT")
        return result
    except BaseException:
        if conn.in_transaction:
            conn.execute("ROLLBACK")
        raise


class Claims:
    """Claims on one delivery table for one target."""

    def __init__(self, conn: sqlite3.Connection, target: str, kind: OutboxTable, lease_s: float) -> None:
        self.conn = conn
        self.target = target
        self.kind = kind
        self.lease_ns = int(lease_s * 1e9)

    def _where_keys(self) -> str:
        return " AND ".join(f"{k} = ?" for k in self.kind.keys)

    # -- bookkeeping ---------------------------------------------------------------------------------

    def pending_to_enrol(self) -> int:
        """How many current revisions (or drive tracks) have no row for this target yet."""
        if self.kind is REPORTS:
            sql = (
                "SELECT count(*) FROM potholes p WHERE NOT EXISTS (SELECT 1 FROM outbox o WHERE o.target = ? "
                "AND o.pothole_uuid = p.uuid AND o.revision = p.revision)"
            )
        else:
            sql = (
                "SELECT count(*) FROM drive_tracks d WHERE NOT EXISTS (SELECT 1 FROM drive_track_outbox o "
                "WHERE o.target = ? AND o.track_id = d.id)"
            )
        return int(self.conn.execute(sql, (self.target,)).fetchone()[0])

    def enrol(self) -> int:
        now = time.time_ns()

        def do() -> int:
            c = self.conn
            if self.kind is REPORTS:
                cur = c.execute(
                    "INSERT OR IGNORE INTO outbox (target, pothole_uuid, revision, state, created_ns, attempts) "
                    "SELECT :t, p.uuid, p.revision, 'pending', :now, 0 FROM potholes p WHERE NOT EXISTS (SELECT 1 "
                    "FROM outbox o WHERE o.target = :t AND o.pothole_uuid = p.uuid AND o.revision = p.revision)",
                    {"t": self.target, "now": now},
                )
                n = cur.rowcount
                if n:
                    c.execute(
                        "UPDATE outbox SET state = 'superseded' WHERE target = ? AND state IN ('pending', 'failed') "
                        "AND revision < (SELECT p.revision FROM potholes p WHERE p.uuid = outbox.pothole_uuid)",
                        (self.target,),
                    )
                return int(n)
            cur = c.execute(
                "INSERT OR IGNORE INTO drive_track_outbox (target, track_id, state, attempts) SELECT :t, d.id, "
                "'pending', 0 FROM drive_tracks d WHERE NOT EXISTS (SELECT 1 FROM drive_track_outbox o WHERE "
                "o.target = :t AND o.track_id = d.id)",
                {"t": self.target},
            )
            return int(cur.rowcount)

        return _immediate(self.conn, do)

    def recover(self) -> int:
        """Make this target's leased and failed rows claimable now (call only while holding its lock)."""

        def do() -> int:
            cur = self.conn.execute(
                f"UPDATE {self.kind.table} SET lease_until_ns = 0 WHERE target = ? AND state IN ('leased', 'failed')",
                (self.target,),
            )
            return int(cur.rowcount)

        return _immediate(self.conn, do)

    def claimable(self, now_ns: int | None = None) -> int:
        now = time.time_ns() if now_ns is None else now_ns
        sql = f"SELECT count(*) FROM {self.kind.table} WHERE target = :t AND {_CLAIMABLE}"
        return int(self.conn.execute(sql, {"t": self.target, "now": now}).fetchone()[0])

    def remaining(self) -> int:
        """Rows of this target not yet delivered (pending, leased or failed)."""
        sql = f"SELECT count(*) FROM {self.kind.table} WHERE target = ? AND state IN ('pending', 'leased', 'failed')"
        return int(self.conn.execute(sql, (self.target,)).fetchone()[0])

    def counts(self) -> dict[str, int]:
        sql = f"SELECT state, count(*) FROM {self.kind.table} WHERE target = ? GROUP BY state"
        return {str(s): int(n) for s, n in self.conn.execute(sql, (self.target,))}

    # -- the protocol --------------------------------------------------------------------------------

    def claim(self, n: int) -> list[tuple[Any, ...]]:
        """Lease up to n claimable rows; their keys ((uuid, revision) or (track_id,))."""
        now = time.time_ns()
        keys = ", ".join(self.kind.keys)

        def do() -> list[tuple[Any, ...]]:
            rows = self.conn.execute(
                f"UPDATE {self.kind.table} SET state = 'leased', lease_until_ns = :until, attempts = attempts + 1 "
                f"WHERE rowid IN (SELECT rowid FROM {self.kind.table} WHERE target = :t AND {_CLAIMABLE} "
                f"ORDER BY {self.kind.order} LIMIT :n) RETURNING {keys}",
                {"t": self.target, "now": now, "until": now + self.lease_ns, "n": n},
            ).fetchall()
            return [tuple(r) for r in rows]

        return _immediate(self.conn, do)

    def delivered(self, keys: Sequence[tuple[Any, ...]]) -> None:
        now = time.time_ns()

        def do() -> None:
            self.conn.executemany(
                f"UPDATE {self.kind.table} SET state = 'delivered', delivered_at_ns = ?, lease_until_ns = NULL, "
                f"last_error = NULL WHERE target = ? AND {self._where_keys()} AND state = 'leased'",
                [(now, self.target, *k) for k in keys],
            )

        _immediate(self.conn, do)

    def failed(self, keys: Sequence[tuple[Any, ...]], error: str, retry_at_ns: int) -> None:
        def do() -> None:
            self.conn.executemany(
                f"UPDATE {self.kind.table} SET state = 'failed', last_error = ?, lease_until_ns = ? "
                f"WHERE target = ? AND {self._where_keys()} AND state = 'leased'",
                [(error[:2000], retry_at_ns, self.target, *k) for k in keys],
            )

        _immediate(self.conn, do)


class Backoff:
    """Exponential backoff with jitter: attempt k waits uniformly in [d/2, d], d = min(cap, base * 2^(k-1))."""

    def __init__(self, base_s: float, cap_s: float = 60.0, rng: random.Random | None = None) -> None:
        self.base_s = base_s
        self.cap_s = cap_s
        self.rng = rng or random.Random()

    def delay(self, attempt: int) -> float:
        d = min(self.cap_s, self.base_s * (2 ** max(0, attempt - 1)))
        return d / 2 + self.rng.uniform(0, d / 2)
