"""The queue's schema and its migrations (PRAGMA user_version is the schema version).

Each migration is a list of SQL statements run in one transaction, after which user_version is set to its
number; a database newer than this code is refused (opening it could silently drop columns it relies on).
Tables are created with sqlite-utils where it fits; the rest is plain SQL so a migration says exactly
what it does.
"""

from __future__ import annotations

import sqlite3
from typing import Any

import sqlite_utils

SCHEMA_VERSION = 3

# Outbox states (the sync tool, issue 11, moves pending -> leased -> delivered | failed -> pending).
OUTBOX_STATES = ("pending", "leased", "delivered", "failed", "superseded")


def _create(db: sqlite_utils.Database, name: str, columns: dict[str, Any], **kw: Any) -> None:
    """CREATE TABLE from sqlite-utils' SQL, executed in the caller's transaction (sqlite-utils' own
    create() would commit it)."""
    db.conn.execute(db.create_table_sql(name, columns, **kw))


def _index(db: sqlite_utils.Database, table: str, columns: list[str], name: str | None = None) -> None:
    index = name or f"idx_{table}_{'_'.join(columns)}"
    cols = ", ".join(f'"{c}"' for c in columns)
    db.conn.execute(f'CREATE INDEX "{index}" ON "{table}" ({cols})')


def _v1(db: sqlite_utils.Database) -> None:
    _create(
        db,
        "potholes",
        {
            "uuid": str,
            "revision": int,
            "created_ns": int,
            "updated_ns": int,
            "first_seen_ns": int,
            "last_seen_ns": int,
            "lat_deg": float,
            "lon_deg": float,
            "position_sigma_m": float,
            "depth_max_m": float,
            "depth_mean_m": float,
            "area_m2": float,
            "volume_m3": float,
            "length_m": float,
            "width_m": float,
            "severity_fhwa": str,
            "severity_astm": str,
            "score": float,
            "observations": int,
            "passes_seen": int,
            "passes_not_seen": int,
            "not_seen_streak": int,
            "status": str,  # active | possibly_repaired
            "pipelines": str,  # JSON list
            "outline_enu_m": str,  # JSON [[east, north], ...] about the centre
            "drive_id": str,  # the drive that last wrote it
        },
        pk="uuid",
        not_null={"uuid", "revision", "lat_deg", "lon_deg", "status"},
    )
    _index(db, "potholes", ["lat_deg", "lon_deg"], "potholes_latlon")
    _create(
        db,
        "measurements",
        {
            "id": int,
            "pothole_uuid": str,
            "revision": int,
            "stamp_ns": int,
            "drive_id": str,
            "depth_max_m": float,
            "depth_mean_m": float,
            "area_m2": float,
            "volume_m3": float,
            "length_m": float,
            "width_m": float,
            "severity_fhwa": str,
            "severity_astm": str,
            "score": float,
            "observations": int,
            "seen": int,  # 1 a pass that saw it, 0 a pass in view that did not
        },
        pk="id",
        foreign_keys=[("pothole_uuid", "potholes", "uuid")],
    )
    _index(db, "measurements", ["pothole_uuid", "revision"])
    _create(
        db,
        "observations",
        {
            "id": int,
            "pothole_uuid": str,
            "revision": int,
            "stamp_ns": int,
            "pipeline": str,
            "method": str,
            "status": str,
            "track_id": int,
            "lat_deg": float,
            "lon_deg": float,
            "position_sigma_m": float,
            "georef": str,  # gnss | dead_reckoning
            "depth_max_m": float,
            "area_m2": float,
            "volume_m3": float,
            "severity_fhwa": str,
            "confidence": float,
            "coverage": float,
            "clock": str,
        },
        pk="id",
        foreign_keys=[("pothole_uuid", "potholes", "uuid")],
    )
    _index(db, "observations", ["pothole_uuid"])
    _create(
        db,
        "evidence",
        {"id": int, "pothole_uuid": str, "revision": int, "stamp_ns": int, "bytes": int, "jpeg": bytes},
        pk="id",
        foreign_keys=[("pothole_uuid", "potholes", "uuid")],
    )
    _index(db, "evidence", ["pothole_uuid"])
    _create(
        db,
        "provenance",
        {
            "pothole_uuid": str,
            "revision": int,
            "software_version": str,
            "config_hash": str,
            "calibration_hash": str,
            "model_hash": str,
            "pipelines": str,  # JSON list
            "clock": str,  # the clocks of the contributing stamps, e.g. "gnss" or "gnss,host"
            "clock_synced": int,  # 0: made while the host clock was not synchronised to GNSS
            "georef": str,  # gnss | dead_reckoning | mixed
        },
        pk=("pothole_uuid", "revision"),
        foreign_keys=[("pothole_uuid", "potholes", "uuid")],
    )
    _create(
        db,
        "outbox",
        {
            "target": str,
            "pothole_uuid": str,
            "revision": int,
            "state": str,
            "created_ns": int,
            "lease_until_ns": int,
            "attempts": int,
            "last_error": str,
            "delivered_at_ns": int,
        },
        pk=("target", "pothole_uuid", "revision"),
        not_null={"state", "attempts"},
        defaults={"state": "pending", "attempts": 0},
        foreign_keys=[("pothole_uuid", "potholes", "uuid")],
    )
    _index(db, "outbox", ["target", "state", "lease_until_ns"], "outbox_claim")
    _create(
        db,
        "drive_tracks",
        {
            "id": int,
            "drive_id": str,
            "start_ns": int,
            "end_ns": int,
            "points": str,  # JSON [[t_ns, lat, lon], ...]
            "half_width_m": float,  # surveyed swath either side of the path
            "min_lat": float,
            "max_lat": float,
            "min_lon": float,
            "max_lon": float,
        },
        pk="id",
    )
    _index(db, "drive_tracks", ["drive_id", "start_ns"])


def _v2(db: sqlite_utils.Database) -> None:
    # delivery state of drive tracks per sync target (the same lease protocol as the outbox)
    _create(
        db,
        "drive_track_outbox",
        {
            "target": str,
            "track_id": int,
            "state": str,
            "lease_until_ns": int,
            "attempts": int,
            "last_error": str,
            "delivered_at_ns": int,
        },
        pk=("target", "track_id"),
        not_null={"state", "attempts"},
        defaults={"state": "pending", "attempts": 0},
        foreign_keys=[("track_id", "drive_tracks", "id")],
    )


def _v3(db: sqlite_utils.Database) -> None:
    # every record write marks the pothole's older outbox rows superseded: look them up by pothole, not by scan
    _index(db, "outbox", ["pothole_uuid", "revision"], "outbox_pothole")


MIGRATIONS = {1: _v1, 2: _v2, 3: _v3}


def rtree_available(conn: sqlite3.Connection) -> bool:
    try:
        conn.execute("CREATE VIRTUAL TABLE temp._probe_rtree USING rtree(id, a, b)")
        conn.execute("DROP TABLE temp._probe_rtree")
        return True
    except sqlite3.OperationalError:
        return False


def current_version(conn: sqlite3.Connection) -> int:
    return int(conn.execute("PRAGMA user_version").fetchone()[0])


def migrate(conn: sqlite3.Connection) -> int:
    """Bring the schema up to SCHEMA_VERSION, one transaction per step; the version now in force."""
    version = current_version(conn)
    if version > SCHEMA_VERSION:
        raise RuntimeError(f"queue schema version {version} is newer than this software's {SCHEMA_VERSION}")
    db = sqlite_utils.Database(conn)
    while version < SCHEMA_VERSION:
        step = version + 1
        conn.execute("BEGIN IMMEDIATE")
        try:
            MIGRATIONS[step](db)
            conn.execute(f"PRAGMA user_version = {step}")
            conn.execute("COMMIT")
        except BaseException:
            conn.execute("ROLLBACK")
            raise
        version = step
    return version
