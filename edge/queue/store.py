"""The Queue: the one SQLite file of pothole records, opened durable (WAL, synchronous=FULL, asserted).

One writer (the tracker) calls :meth:`Queue.write`, which stores a record, its measurement history row,
the observations that made it, its provenance, its evidence JPEG and one outbox row per sync target in
ONE transaction (BEGIN IMMEDIATE ... COMMIT): after a crash either all of it is there or none of it.
Readers (`pothole list/show/export`) open read-only. See docs/queue.md for the tables.
"""

from __future__ import annotations

import json
import logging
import sqlite3
import time
import uuid as uuidlib
from collections.abc import Iterator, Sequence
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

from edge.queue import disk
from edge.queue.schema import SCHEMA_VERSION, migrate, rtree_available
from edge.queue.spatial import SpatialIndex

log = logging.getLogger("edge.queue")

DEFAULT_TARGET = "file"  # the embedded default sync target when the config names none


class QueueError(RuntimeError):
    """The queue cannot be opened or used as required (named path and reason)."""


class QueueFullError(QueueError):
    """The record did not fit (disk full or max_db_bytes reached) even without its evidence."""


@dataclass
class PotholeRecord:
    """What the tracker stores: a fused pothole. uuid None: a new record (a UUID is minted)."""

    lat_deg: float
    lon_deg: float
    position_sigma_m: float
    first_seen_ns: int
    last_seen_ns: int
    observations: int
    pipelines: list[str]
    drive_id: str
    uuid: str | None = None
    depth_max_m: float | None = None
    depth_mean_m: float | None = None
    area_m2: float | None = None
    volume_m3: float | None = None
    length_m: float | None = None
    width_m: float | None = None
    severity_fhwa: str | None = None
    severity_astm: str | None = None
    score: float | None = None
    outline_enu_m: list[list[float]] = field(default_factory=list)


@dataclass
class ObservationRow:
    stamp_ns: int
    pipeline: str
    method: str
    status: str
    track_id: int
    lat_deg: float
    lon_deg: float
    position_sigma_m: float
    georef: str
    depth_max_m: float | None = None
    area_m2: float | None = None
    volume_m3: float | None = None
    severity_fhwa: str | None = None
    confidence: float = 0.0
    coverage: float = 0.0
    clock: str = "host"


@dataclass
class Provenance:
    software_version: str
    config_hash: str
    calibration_hash: str
    model_hash: str
    pipelines: list[str]
    clock: str
    clock_synced: bool
    georef: str


@dataclass
class DriveTrack:
    """Where the vehicle surveyed: points (t_ns, lat, lon) and the swath seen either side."""

    drive_id: str
    points: list[tuple[int, float, float]]
    half_width_m: float


@dataclass
class StoreResult:
    uuid: str
    revision: int
    created: bool
    evidence_stored: bool
    status: str


# the measurements of a pothole record, in column order (the tracker, the exports and the sync use this list)
MEASUREMENT_FIELDS: tuple[str, ...] = (
    "depth_max_m",
    "depth_mean_m",
    "area_m2",
    "volume_m3",
    "length_m",
    "width_m",
    "severity_fhwa",
    "severity_astm",
    "score",
)


@dataclass
class StoredPothole:
    uuid: str
    revision: int
    created_ns: int
    updated_ns: int
    first_seen_ns: int
    last_seen_ns: int
    lat_deg: float
    lon_deg: float
    position_sigma_m: float
    depth_max_m: float | None
    depth_mean_m: float | None
    area_m2: float | None
    volume_m3: float | None
    length_m: float | None
    width_m: float | None
    severity_fhwa: str | None
    severity_astm: str | None
    score: float | None
    observations: int
    passes_seen: int
    passes_not_seen: int
    not_seen_streak: int
    status: str
    pipelines: list[str]
    outline_enu_m: list[list[float]]
    drive_id: str

    @classmethod
    def from_row(cls, row: sqlite3.Row) -> StoredPothole:
        d = dict(row)
        d["pipelines"] = json.loads(d["pipelines"] or "[]")
        d["outline_enu_m"] = json.loads(d["outline_enu_m"] or "[]")
        names = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in d.items() if k in names})


def _software_version() -> str:
    try:
        from importlib.metadata import version

        return version("pothole-edge")
    except Exception:  # not installed as a distribution (a source checkout)
        return "0+source"


SOFTWARE_VERSION = _software_version()


class Queue:
    """The local queue. ``readonly`` for list/show/export; else the one writer of pothole records."""

    def __init__(
        self,
        path: str | Path,
        *,
        targets: Sequence[str] = (),
        readonly: bool = False,
        max_db_bytes: int = 0,
        evidence_max_bytes: int = 512 * 1024 * 1024,
        use_rtree: bool = True,
    ) -> None:
        self.path = Path(path)
        self.readonly = readonly
        self.targets = list(targets) or [DEFAULT_TARGET]
        self.evidence_max_bytes = evidence_max_bytes
        self.evidence_skipped = 0
        try:
            if readonly:
                if not self.path.exists():
                    raise QueueError(f"queue {self.path}: no such file")
                self.conn = sqlite3.connect(f"file:{self.path}?mode=ro", uri=True, isolation_level=None, timeout=10)
            else:
                self.path.parent.mkdir(parents=True, exist_ok=True)
                self.conn = sqlite3.connect(str(self.path), isolation_level=None, timeout=10)
            self.conn.row_factory = sqlite3.Row
            self._configure(max_db_bytes)
            if readonly:
                version = int(self.conn.execute("PRAGMA user_version").fetchone()[0])
                if version != SCHEMA_VERSION:
                    raise QueueError(
                        f"queue {self.path}: schema version {version}, this software reads {SCHEMA_VERSION}"
                    )
            else:
                migrate(self.conn)
            self.spatial = SpatialIndex(
                self.conn, use_rtree=use_rtree and rtree_available(self.conn), writable=not readonly
            )
        except sqlite3.Error as exc:
            raise QueueError(f"queue {self.path}: {exc}") from exc
        except RuntimeError as exc:
            if isinstance(exc, QueueError):
                raise
            raise QueueError(f"queue {self.path}: {exc}") from exc

    # -- opening ---------------------------------------------------------------------------------

    def _configure(self, max_db_bytes: int) -> None:
        c = self.conn
        c.execute("PRAGMA busy_timeout = 10000")
        if not self.readonly:
            mode = str(c.execute("PRAGMA journal_mode = WAL").fetchone()[0]).lower()
            if mode != "wal":
                raise QueueError(f"queue {self.path}: journal_mode is {mode!r}, WAL required")
            c.execute("PRAGMA synchronous = FULL")
            c.execute("PRAGMA foreign_keys = ON")
            self.set_max_db_bytes(max_db_bytes)
        p = self.pragmas()
        if p["journal_mode"] != "wal" and self.path.stat().st_size > 0:
            raise QueueError(f"queue {self.path}: journal_mode is {p['journal_mode']!r}, WAL required")
        if not self.readonly and p["synchronous"] != 2:
            raise QueueError(f"queue {self.path}: synchronous is {p['synchronous']}, FULL (2) required")

    def set_max_db_bytes(self, max_db_bytes: int) -> None:
        """Cap the file (SQLite's max_page_count); 0 lifts the cap to SQLite's own maximum."""
        page = int(self.conn.execute("PRAGMA page_size").fetchone()[0])
        pages = max_db_bytes // page if max_db_bytes > 0 else 4294967294
        self.conn.execute(f"PRAGMA max_page_count = {int(pages)}")

    def pragmas(self) -> dict[str, Any]:
        c = self.conn
        return {
            "journal_mode": str(c.execute("PRAGMA journal_mode").fetchone()[0]).lower(),
            "synchronous": int(c.execute("PRAGMA synchronous").fetchone()[0]),
            "foreign_keys": int(c.execute("PRAGMA foreign_keys").fetchone()[0]),
            "user_version": int(c.execute("PRAGMA user_version").fetchone()[0]),
            "max_page_count": int(c.execute("PRAGMA max_page_count").fetchone()[0]),
            "spatial_index": self.spatial.kind if hasattr(self, "spatial") else "",
        }

    def integrity_check(self) -> str:
        return str(self.conn.execute("PRAGMA integrity_check").fetchone()[0])

    def close(self) -> None:
        self.conn.close()

    def __enter__(self) -> Queue:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- writing ---------------------------------------------------------------------------------

    def _transaction(self, fn: Any, *args: Any) -> Any:
        if self.readonly:
            raise QueueError(f"queue {self.path} is open read-only")
        c = self.conn
        c.execute("BEGIN IMMEDIATE")
        try:
            result = fn(*args)
            c.execute("COMMIT")
            return result
        except BaseException:
            if c.in_transaction:
                c.execute("ROLLBACK")
            raise

    def write(
        self,
        record: PotholeRecord,
        observations: Sequence[ObservationRow],
        provenance: Provenance,
        evidence_jpeg: bytes | None = None,
    ) -> StoreResult:
        """Store a new record or a new revision of one (record.uuid set), all in one transaction.

        Disk pressure: on SQLITE_FULL the transaction is rolled back, synced evidence shed and the record
        retried without its evidence; QueueFullError if it still does not fit (nothing was written).
        """
        try:
            result: StoreResult = self._transaction(self._write, record, observations, provenance, evidence_jpeg)
            return result
        except sqlite3.Error as exc:
            if not disk.is_full_error(exc):
                raise QueueError(f"queue {self.path}: write failed: {exc}") from exc
            log.warning("queue full writing a record: %s; shedding synced evidence and retrying without evidence", exc)
        try:
            self._transaction(disk.shed_synced_evidence, self.conn, len(evidence_jpeg or b"") + 256 * 1024)
        except sqlite3.Error as exc:
            log.warning("shedding evidence failed: %s", exc)
        try:
            if evidence_jpeg is not None:
                self.evidence_skipped += 1
            result = self._transaction(self._write, record, observations, provenance, None)
            return result
        except sqlite3.Error as exc:
            if disk.is_full_error(exc):
                raise QueueFullError(f"queue {self.path} is full (disk or max_db_bytes): {exc}") from exc
            raise QueueError(f"queue {self.path}: write failed: {exc}") from exc

    def _write(
        self,
        rec: PotholeRecord,
        observations: Sequence[ObservationRow],
        prov: Provenance,
        evidence_jpeg: bytes | None,
    ) -> StoreResult:
        c = self.conn
        now = time.time_ns()
        old = c.execute("SELECT * FROM potholes WHERE uuid = ?", (rec.uuid,)).fetchone() if rec.uuid else None
        uuid = rec.uuid or str(uuidlib.uuid4())
        values = {
            k: v for k, v in asdict(rec).items() if k not in ("uuid", "pipelines", "outline_enu_m", "observations")
        }
        values["outline_enu_m"] = json.dumps(rec.outline_enu_m)
        if old is None:
            revision = 1
            values.update(
                uuid=uuid,
                revision=revision,
                created_ns=now,
                updated_ns=now,
                observations=rec.observations,
                passes_seen=1,
                passes_not_seen=0,
                not_seen_streak=0,
                status="active",
                pipelines=json.dumps(sorted(set(rec.pipelines))),
            )
            cols = ", ".join(values)
            c.execute(f"INSERT INTO potholes ({cols}) VALUES ({', '.join('?' * len(values))})", list(values.values()))
        else:
            revision = int(old["revision"]) + 1
            values.update(
                revision=revision,
                updated_ns=now,
                first_seen_ns=min(int(old["first_seen_ns"]), rec.first_seen_ns),
                last_seen_ns=max(int(old["last_seen_ns"]), rec.last_seen_ns),
                observations=int(old["observations"]) + rec.observations,
                passes_seen=int(old["passes_seen"]) + 1,
                not_seen_streak=0,
                status="active",
                pipelines=json.dumps(sorted(set(json.loads(old["pipelines"] or "[]")) | set(rec.pipelines))),
            )
            sets = ", ".join(f"{k} = ?" for k in values)
            c.execute(f"UPDATE potholes SET {sets} WHERE uuid = ?", [*values.values(), uuid])
        self._history(uuid, revision, rec.last_seen_ns, rec.drive_id, rec.observations, seen=True, rec=rec)
        if observations:
            c.executemany(
                "INSERT INTO observations (pothole_uuid, revision, stamp_ns, pipeline, method, status, track_id, "
                "lat_deg, lon_deg, position_sigma_m, georef, depth_max_m, area_m2, volume_m3, severity_fhwa, "
                "confidence, coverage, clock) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                [
                    (
                        uuid,
                        revision,
                        o.stamp_ns,
                        o.pipeline,
                        o.method,
                        o.status,
                        o.track_id,
                        o.lat_deg,
                        o.lon_deg,
                        o.position_sigma_m,
                        o.georef,
                        o.depth_max_m,
                        o.area_m2,
                        o.volume_m3,
                        o.severity_fhwa,
                        o.confidence,
                        o.coverage,
                        o.clock,
                    )
                    for o in observations
                ],
            )
        self._provenance(uuid, revision, prov)
        self._outbox(uuid, revision, now)
        stored_evidence = False
        if evidence_jpeg:
            if disk.room_for_evidence(c, len(evidence_jpeg), self.evidence_max_bytes):
                c.execute(
                    "INSERT INTO evidence (pothole_uuid, revision, stamp_ns, bytes, jpeg) VALUES (?, ?, ?, ?, ?)",
                    (uuid, revision, rec.last_seen_ns, len(evidence_jpeg), evidence_jpeg),
                )
                stored_evidence = True
            else:
                self.evidence_skipped += 1
                log.warning(
                    "evidence budget %d bytes reached: record %s stored without evidence", self.evidence_max_bytes, uuid
                )
        return StoreResult(uuid, revision, old is None, stored_evidence, "active")

    def _history(
        self,
        uuid: str,
        revision: int,
        stamp_ns: int,
        drive_id: str,
        n: int,
        *,
        seen: bool,
        rec: PotholeRecord | StoredPothole,
    ) -> None:
        self.conn.execute(
            "INSERT INTO measurements (pothole_uuid, revision, stamp_ns, drive_id, depth_max_m, depth_mean_m, "
            "area_m2, volume_m3, length_m, width_m, severity_fhwa, severity_astm, score, observations, seen) "
            "VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
            (
                uuid,
                revision,
                stamp_ns,
                drive_id,
                rec.depth_max_m,
                rec.depth_mean_m,
                rec.area_m2,
                rec.volume_m3,
                rec.length_m,
                rec.width_m,
                rec.severity_fhwa,
                rec.severity_astm,
                rec.score,
                n,
                1 if seen else 0,
            ),
        )

    def _provenance(self, uuid: str, revision: int, p: Provenance) -> None:
        self.conn.execute(
            "INSERT INTO provenance (pothole_uuid, revision, software_version, config_hash, calibration_hash, "
            "model_hash, pipelines, clock, clock_synced, georef) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
            (
                uuid,
                revision,
                p.software_version,
                p.config_hash,
                p.calibration_hash,
                p.model_hash,
                json.dumps(sorted(set(p.pipelines))),
                p.clock,
                1 if p.clock_synced else 0,
                p.georef,
            ),
        )

    def _outbox(self, uuid: str, revision: int, now: int) -> None:
        c = self.conn
        # an older revision not yet sent need not be: the target receives the newest one
        c.execute(
            "UPDATE outbox SET state = 'superseded' WHERE pothole_uuid = ? AND revision < ? AND state IN "
            "('pending', 'failed')",
            (uuid, revision),
        )
        c.executemany(
            "INSERT INTO outbox (target, pothole_uuid, revision, state, created_ns, attempts) VALUES (?, ?, ?, "
            "'pending', ?, 0)",
            [(t, uuid, revision, now) for t in self.targets],
        )

    def record_not_seen(
        self, uuid: str, stamp_ns: int, drive_id: str, repaired_after_passes: int, provenance: Provenance
    ) -> StoreResult:
        """A pass that had the pothole in view and did not see it: counted; after N in a row, marked
        possibly_repaired. A new revision (with its outbox rows), so the agency learns of it too."""

        def do() -> StoreResult:
            c = self.conn
            old = c.execute("SELECT * FROM potholes WHERE uuid = ?", (uuid,)).fetchone()
            if old is None:
                raise QueueError(f"queue {self.path}: no pothole {uuid}")
            revision = int(old["revision"]) + 1
            streak = int(old["not_seen_streak"]) + 1
            status = "possibly_repaired" if streak >= repaired_after_passes else str(old["status"])
            now = time.time_ns()
            c.execute(
                "UPDATE potholes SET revision = ?, updated_ns = ?, passes_not_seen = passes_not_seen + 1, "
                "not_seen_streak = ?, status = ?, drive_id = ? WHERE uuid = ?",
                (revision, now, streak, status, drive_id, uuid),
            )
            stored = StoredPothole.from_row(old)
            self._history(uuid, revision, stamp_ns, drive_id, 0, seen=False, rec=stored)
            self._provenance(uuid, revision, provenance)
            self._outbox(uuid, revision, now)
            return StoreResult(uuid, revision, False, False, status)

        try:
            result: StoreResult = self._transaction(do)
            return result
        except sqlite3.Error as exc:
            if disk.is_full_error(exc):
                raise QueueFullError(f"queue {self.path} is full: {exc}") from exc
            raise QueueError(f"queue {self.path}: write failed: {exc}") from exc

    def add_drive_track(self, track: DriveTrack) -> int | None:
        """Store a stretch of surveyed path (with a delivery row per target); None when it has no points."""
        if not track.points:
            return None
        lats = [p[1] for p in track.points]
        lons = [p[2] for p in track.points]

        def do() -> int:
            cur = self.conn.execute(
                "INSERT INTO drive_tracks (drive_id, start_ns, end_ns, points, half_width_m, min_lat, max_lat, "
                "min_lon, max_lon) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)",
                (
                    track.drive_id,
                    track.points[0][0],
                    track.points[-1][0],
                    json.dumps([list(p) for p in track.points]),
                    track.half_width_m,
                    min(lats),
                    max(lats),
                    min(lons),
                    max(lons),
                ),
            )
            tid = int(cur.lastrowid or 0)
            self.conn.executemany(
                "INSERT INTO drive_track_outbox (target, track_id, state, attempts) VALUES (?, ?, 'pending', 0)",
                [(t, tid) for t in self.targets],
            )
            return tid

        try:
            tid: int = self._transaction(do)
            return tid
        except sqlite3.Error as exc:
            if disk.is_full_error(exc):
                raise QueueFullError(f"queue {self.path} is full: {exc}") from exc
            raise QueueError(f"queue {self.path}: write failed: {exc}") from exc

    # -- reading ---------------------------------------------------------------------------------

    def get(self, uuid: str) -> StoredPothole | None:
        row = self.conn.execute("SELECT * FROM potholes WHERE uuid = ?", (uuid,)).fetchone()
        return StoredPothole.from_row(row) if row is not None else None

    def potholes(self, status: str | None = None) -> Iterator[StoredPothole]:
        sql = "SELECT * FROM potholes" + (" WHERE status = ?" if status else "") + " ORDER BY first_seen_ns, uuid"
        for row in self.conn.execute(sql, (status,) if status else ()):
            yield StoredPothole.from_row(row)

    def count(self) -> int:
        return int(self.conn.execute("SELECT count(*) FROM potholes").fetchone()[0])

    def nearby(self, lat_deg: float, lon_deg: float, radius_m: float) -> list[StoredPothole]:
        out = []
        for uuid, _la, _lo in self.spatial.candidate_uuids(lat_deg, lon_deg, radius_m):
            p = self.get(uuid)
            if p is not None:
                out.append(p)
        return out

    def rows(self, table: str, uuid: str) -> list[dict[str, Any]]:
        """Rows of a per-record table (measurements, observations, provenance, outbox, evidence metadata)."""
        if table not in ("measurements", "observations", "provenance", "outbox", "evidence"):
            raise ValueError(f"no per-record table {table!r}")
        cols = "id, pothole_uuid, revision, stamp_ns, bytes" if table == "evidence" else "*"
        order = "revision" if table in ("provenance", "outbox") else "id"
        return [
            dict(r)
            for r in self.conn.execute(f"SELECT {cols} FROM {table} WHERE pothole_uuid = ? ORDER BY {order}", (uuid,))
        ]

    def evidence(self, uuid: str) -> bytes | None:
        row = self.conn.execute(
            "SELECT jpeg FROM evidence WHERE pothole_uuid = ? ORDER BY revision DESC, id DESC LIMIT 1", (uuid,)
        ).fetchone()
        return bytes(row[0]) if row is not None else None

    def drive_tracks(self) -> list[dict[str, Any]]:
        return [dict(r) for r in self.conn.execute("SELECT * FROM drive_tracks ORDER BY start_ns, id")]
