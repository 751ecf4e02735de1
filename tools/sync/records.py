"""What a sync delivers, read from the queue: a pothole report (one vehicle's record of one pothole, at its
current revision, with its provenance and newest evidence) and a drive track (a stretch of surveyed path).

Read in one read transaction so a batch is a consistent snapshot while the tracker goes on writing.
"""

from __future__ import annotations

import json
import math
import sqlite3
from collections.abc import Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from typing import Any

from edge.queue.store import StoredPothole
from tools.queue_cmds import FIELDS as QUEUE_FIELDS


@dataclass
class Report:
    """One pothole record of one vehicle at the revision the queue holds now."""

    vehicle: str
    pothole: StoredPothole
    provenance: dict[str, Any] = field(default_factory=dict)
    evidence_jpeg: bytes | None = None

    @property
    def uuid(self) -> str:
        return self.pothole.uuid

    @property
    def revision(self) -> int:
        return self.pothole.revision


@dataclass
class Track:
    """One stored stretch of surveyed path (queue table drive_tracks)."""

    vehicle: str
    track_id: int
    drive_id: str
    start_ns: int
    end_ns: int
    half_width_m: float
    points: list[tuple[int, float, float]]  # (t_ns, lat_deg, lon_deg)


def iso_utc(ns: int | None) -> str | None:
    """ISO 8601 UTC with milliseconds and 'Z' (the GeoPackage DATETIME form), None for None."""
    if ns is None:
        return None
    dt = datetime.fromtimestamp(ns / 1e9, tz=UTC)
    return dt.strftime("%Y-%m-%dT%H:%M:%S.") + f"{dt.microsecond // 1000:03d}Z"


def finite(v: float | None) -> float | None:
    """JSON and most GIS readers have no NaN/inf: such a value travels as null."""
    return v if v is None or math.isfinite(v) else None


def _in(n: int) -> str:
    return ", ".join("?" * n)


def read_reports(
    conn: sqlite3.Connection, uuids: Sequence[str], vehicle: str, *, evidence: bool = True
) -> list[Report]:
    """The current state of each named pothole (each uuid once), in one read transaction."""
    wanted = sorted(set(uuids))
    if not wanted:
        return []
    own = not conn.in_transaction
    if own:
        conn.execute("BEGIN")
    try:
        out: dict[str, Report] = {}
        for chunk in _chunks(wanted, 500):
            for row in conn.execute(f"SELECT * FROM potholes WHERE uuid IN ({_in(len(chunk))})", chunk):
                p = StoredPothole.from_row(row)
                out[p.uuid] = Report(vehicle, p)
            for row in conn.execute(
                "SELECT pr.* FROM provenance pr JOIN potholes p ON p.uuid = pr.pothole_uuid AND "
                f"p.revision = pr.revision WHERE pr.pothole_uuid IN ({_in(len(chunk))})",
                chunk,
            ):
                d = dict(row)
                uuid = d.pop("pothole_uuid")
                d.pop("revision")
                d["pipelines"] = json.loads(d["pipelines"] or "[]")
                d["clock_synced"] = bool(d["clock_synced"])
                if uuid in out:
                    out[uuid].provenance = d
            if evidence:
                for row in conn.execute(
                    "SELECT pothole_uuid, jpeg FROM evidence WHERE id IN (SELECT max(id) FROM evidence WHERE "
                    f"pothole_uuid IN ({_in(len(chunk))}) GROUP BY pothole_uuid)",
                    chunk,
                ):
                    if row[0] in out:
                        out[row[0]].evidence_jpeg = bytes(row[1])
    finally:
        if own:
            conn.execute("COMMIT")
    return [out[u] for u in wanted if u in out]


def read_tracks(conn: sqlite3.Connection, ids: Sequence[int], vehicle: str) -> list[Track]:
    wanted = sorted(set(ids))
    out: list[Track] = []
    for chunk in _chunks(wanted, 500):
        for row in conn.execute(f"SELECT * FROM drive_tracks WHERE id IN ({_in(len(chunk))}) ORDER BY id", chunk):
            pts = [(int(t), float(la), float(lo)) for t, la, lo in json.loads(row["points"] or "[]")]
            out.append(
                Track(
                    vehicle=vehicle,
                    track_id=int(row["id"]),
                    drive_id=str(row["drive_id"]),
                    start_ns=int(row["start_ns"]),
                    end_ns=int(row["end_ns"]),
                    half_width_m=float(row["half_width_m"]),
                    points=pts,
                )
            )
    return out


def _chunks(items: Sequence[Any], n: int) -> list[Sequence[Any]]:
    return [items[i : i + n] for i in range(0, len(items), n)]


# -- the flat field set of the file targets (GeoPackage columns, GeoJSON properties) -----------------------

_INT = {"revision", "observations", "passes_seen", "passes_not_seen", "not_seen_streak"}
_NS = {"first_seen_ns", "last_seen_ns", "updated_ns", "created_ns"}
_TEXT = {"uuid", "vehicle", "status", "severity_fhwa", "severity_astm", "drive_id", "pipelines", "outline_enu_m"}
_PROVENANCE = ("software_version", "config_hash", "calibration_hash", "model_hash", "clock", "clock_synced", "georef")


def _field_type(name: str) -> str:
    if name in _INT or name in _NS:
        return "int"
    if name in _TEXT or name in _PROVENANCE[:-2] or name == "georef":
        return "text"
    if name in ("first_seen", "last_seen"):
        return "datetime"
    if name == "clock_synced":
        return "bool"
    return "float"


# the queue's own export fields (tools/queue_cmds.py), then what a delivered report adds
REPORT_FIELDS: tuple[str, ...] = (
    "uuid",
    "vehicle",
    *(f for f in QUEUE_FIELDS if f != "uuid"),
    "not_seen_streak",
    "created_ns",
    "first_seen",
    "last_seen",
    "drive_id",
    "pipelines",
    "outline_enu_m",
    *_PROVENANCE,
)
REPORT_FIELD_TYPES: dict[str, str] = {f: _field_type(f) for f in REPORT_FIELDS}

TRACK_FIELDS: dict[str, str] = {
    "vehicle": "text",
    "track_id": "int",
    "drive_id": "text",
    "start_ns": "int",
    "end_ns": "int",
    "start_time": "datetime",
    "end_time": "datetime",
    "half_width_m": "float",
    "points": "int",
    "times_ns": "text",  # JSON list, one time per vertex
}


def report_properties(r: Report) -> dict[str, Any]:
    """The report as flat typed values (pipelines comma-separated, outline as JSON text)."""
    p = r.pothole
    out: dict[str, Any] = {}
    for f in REPORT_FIELDS:
        if f == "vehicle":
            v: Any = r.vehicle
        elif f == "first_seen":
            v = iso_utc(p.first_seen_ns)
        elif f == "last_seen":
            v = iso_utc(p.last_seen_ns)
        elif f == "pipelines":
            v = ",".join(p.pipelines)
        elif f == "outline_enu_m":
            v = json.dumps(p.outline_enu_m)
        elif f in _PROVENANCE:
            v = r.provenance.get(f)
        else:
            v = getattr(p, f)
        if REPORT_FIELD_TYPES[f] == "float" and v is not None:
            v = finite(float(v))
        out[f] = v
    return out


def track_properties(t: Track) -> dict[str, Any]:
    return {
        "vehicle": t.vehicle,
        "track_id": t.track_id,
        "drive_id": t.drive_id,
        "start_ns": t.start_ns,
        "end_ns": t.end_ns,
        "start_time": iso_utc(t.start_ns),
        "end_time": iso_utc(t.end_ns),
        "half_width_m": finite(t.half_width_m),
        "points": len(t.points),
        "times_ns": json.dumps([p[0] for p in t.points]),
    }
