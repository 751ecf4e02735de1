"""The file targets: ``file:PATH.gpkg`` (OGC GeoPackage) and ``file:PATH.geojson`` (RFC 7946), which QGIS and
ArcGIS open directly. Both are upserted by report UUID (a newer revision replaces an older one, the same
revision again changes nothing) and hold drive tracks (the GeoPackage as a second layer, GeoJSON in the
sibling file ``PATH.tracks.geojson``). Fields: docs/sync.md.
"""

from __future__ import annotations

import json
import sqlite3
from pathlib import Path
from typing import Any

from tools.sync import gpkg
from tools.sync.geojson import read_collection, report_feature, track_feature, write_collection
from tools.sync.records import (
    REPORT_FIELD_TYPES,
    TRACK_FIELDS,
    Report,
    Track,
    report_properties,
    track_properties,
)
from tools.sync.target import Target, TargetError

REPORT_LAYER = "pothole_report"
TRACK_LAYER = "drive_track"


def _bbox(xy: list[tuple[float, float]]) -> tuple[float, float, float, float] | None:
    if not xy:
        return None
    xs = [p[0] for p in xy]
    ys = [p[1] for p in xy]
    return min(xs), min(ys), max(xs), max(ys)


def _sqlite_error(path: Path, exc: sqlite3.Error) -> TargetError:
    msg = str(exc)
    if isinstance(exc, sqlite3.DatabaseError) and ("not a database" in msg or "malformed" in msg):
        return TargetError(f"{path}: {msg}", "refused")
    return TargetError(f"{path}: {msg}", "unavailable")


class GeoPackageTarget(Target):
    def __init__(self, name: str, path: Path, *, evidence: bool = True) -> None:
        self.name = name
        self.path = path
        self.evidence = evidence
        self.conn: sqlite3.Connection | None = None
        self.report_columns: dict[str, str] = {**REPORT_FIELD_TYPES, "evidence_jpeg": "blob"}

    def describe(self) -> str:
        return f"GeoPackage {self.path}"

    def open(self) -> None:
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            conn = sqlite3.connect(str(self.path), isolation_level=None, timeout=30)
            conn.execute("PRAGMA synchronous = FULL")
            conn.execute("BEGIN IMMEDIATE")
            try:
                if not gpkg.is_geopackage(conn):
                    if gpkg.has_tables(conn):
                        raise TargetError(f"{self.path}: an SQLite file that is not a GeoPackage; refusing", "refused")
                    gpkg.create_core(conn)
                self._ensure_layer(conn, REPORT_LAYER, "POINT", self.report_columns, ("uuid",), "pothole reports")
                self._ensure_layer(
                    conn, TRACK_LAYER, "LINESTRING", TRACK_FIELDS, ("vehicle", "drive_id", "track_id"), "drive tracks"
                )
                conn.execute("COMMIT")
            except BaseException:
                if conn.in_transaction:
                    conn.execute("ROLLBACK")
                conn.close()
                raise
            self.conn = conn
        except sqlite3.Error as exc:
            raise _sqlite_error(self.path, exc) from exc
        except OSError as exc:
            raise TargetError(f"{self.path}: {exc}", "unavailable") from exc

    @staticmethod
    def _ensure_layer(
        conn: sqlite3.Connection,
        table: str,
        geometry_type: str,
        columns: dict[str, str],
        unique: tuple[str, ...],
        description: str,
    ) -> None:
        have = {str(r[1]) for r in conn.execute(f'PRAGMA table_info("{table}")')}
        if not have:
            gpkg.create_feature_table(conn, table, geometry_type, columns, unique=unique, description=description)
            return
        for col, typ in columns.items():  # a file written by an older version: add what it lacks
            if col not in have:
                conn.execute(f'ALTER TABLE "{table}" ADD COLUMN "{col}" {gpkg.SQL_TYPES[typ]}')

    def _transaction(self, fn: Any) -> None:
        if self.conn is None:
            raise TargetError(f"{self.path}: not open", "unavailable")
        c = self.conn
        try:
            c.execute("BEGIN IMMEDIATE")
            try:
                fn(c)
                c.execute("COMMIT")
            except BaseException:
                if c.in_transaction:
                    c.execute("ROLLBACK")
                raise
        except sqlite3.IntegrityError as exc:
            raise TargetError(f"{self.path}: {exc}", "rejected") from exc
        except sqlite3.Error as exc:
            raise _sqlite_error(self.path, exc) from exc

    def deliver_reports(self, reports: list[Report]) -> None:
        cols = list(self.report_columns)
        names = ", ".join(f'"{c}"' for c in ["geom", *cols])
        sets = ", ".join(f'"{c}" = excluded."{c}"' for c in ["geom", *cols] if c != "uuid")
        sql = (
            f"INSERT INTO {REPORT_LAYER} ({names}) VALUES ({', '.join('?' * (len(cols) + 1))}) "
            f"ON CONFLICT (uuid) DO UPDATE SET {sets} WHERE excluded.revision > {REPORT_LAYER}.revision"
        )
        rows = []
        for r in reports:
            props = report_properties(r)
            props["evidence_jpeg"] = r.evidence_jpeg if self.evidence else None
            rows.append([gpkg.gp_point(r.pothole.lon_deg, r.pothole.lat_deg), *(props[c] for c in cols)])
        bbox = _bbox([(r.pothole.lon_deg, r.pothole.lat_deg) for r in reports])

        def do(c: sqlite3.Connection) -> None:
            c.executemany(sql, rows)
            gpkg.touch_contents(c, REPORT_LAYER, bbox)

        self._transaction(do)

    def deliver_tracks(self, tracks: list[Track]) -> None:
        cols = list(TRACK_FIELDS)
        names = ", ".join(f'"{c}"' for c in ["geom", *cols])
        sql = f"INSERT OR IGNORE INTO {TRACK_LAYER} ({names}) VALUES ({', '.join('?' * (len(cols) + 1))})"
        rows = []
        xy: list[tuple[float, float]] = []
        for t in tracks:
            coords = [(lon, lat) for _t, lat, lon in t.points]
            if len(coords) == 1:
                coords = coords * 2
            xy += coords
            props = track_properties(t)
            rows.append([gpkg.gp_linestring(coords), *(props[c] for c in cols)])

        def do(c: sqlite3.Connection) -> None:
            c.executemany(sql, rows)
            gpkg.touch_contents(c, TRACK_LAYER, _bbox(xy))

        self._transaction(do)

    def close(self) -> None:
        if self.conn is not None:
            self.conn.close()
            self.conn = None


class GeoJsonTarget(Target):
    """Each batch rewrites the whole file atomically, so it asks for few, large batches."""

    max_batch = 100_000

    def __init__(self, name: str, path: Path) -> None:
        self.name = name
        self.path = path
        self.tracks_path = path.with_name(f"{path.stem}.tracks{path.suffix}")
        self.reports: dict[str, dict[str, Any]] = {}
        self.tracks: dict[str, dict[str, Any]] = {}

    def describe(self) -> str:
        return f"GeoJSON {self.path}"

    def open(self) -> None:
        try:
            self.reports = {str(f.get("id")): f for f in read_collection(self.path)}
            self.tracks = {str(f.get("id")): f for f in read_collection(self.tracks_path)}
        except (ValueError, json.JSONDecodeError) as exc:
            raise TargetError(f"{self.path}: {exc}; refusing to overwrite it", "refused") from exc
        except OSError as exc:
            raise TargetError(f"{self.path}: {exc}", "unavailable") from exc

    def _write(self, path: Path, features: dict[str, dict[str, Any]], name: str) -> None:
        try:
            write_collection(path, list(features.values()), name)
        except ValueError as exc:  # a value JSON cannot carry
            raise TargetError(f"{path}: {exc}", "rejected") from exc
        except OSError as exc:
            raise TargetError(f"{path}: {exc}", "unavailable") from exc

    def deliver_reports(self, reports: list[Report]) -> None:
        merged = dict(self.reports)
        for r in reports:
            old = merged.get(r.uuid)
            if old is None or int(old["properties"].get("revision") or 0) < r.revision:
                merged[r.uuid] = report_feature(r)
        self._write(self.path, merged, REPORT_LAYER)
        self.reports = merged

    def deliver_tracks(self, tracks: list[Track]) -> None:
        merged = dict(self.tracks)
        for t in tracks:
            f = track_feature(t)
            merged.setdefault(str(f["id"]), f)
        self._write(self.tracks_path, merged, TRACK_LAYER)
        self.tracks = merged

    def close(self) -> None:
        pass
