"""RFC 7946 GeoJSON: features of reports and drive tracks, and an atomic FeatureCollection file write.

Coordinates are [longitude, latitude] in WGS 84 (RFC 7946 has no "crs" member: readers take EPSG:4326).
The file is replaced, never edited: written to a temporary file in the same folder, fsync'ed, renamed over
the old one and the folder fsync'ed, so a reader (or a sync killed at any moment) sees the old file or the
new one, never half of one.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Any

from tools.sync.records import Report, Track, report_properties, track_properties


def report_feature(r: Report) -> dict[str, Any]:
    p = r.pothole
    return {
        "type": "Feature",
        "id": p.uuid,
        "geometry": {"type": "Point", "coordinates": [p.lon_deg, p.lat_deg]},
        "properties": report_properties(r),
    }


def track_feature(t: Track) -> dict[str, Any]:
    coords = [[lon, lat] for _t, lat, lon in t.points]
    if len(coords) == 1:  # a LineString needs two positions
        coords = coords * 2
    return {
        "type": "Feature",
        "id": f"{t.vehicle}/{t.drive_id}/{t.track_id}",
        "geometry": {"type": "LineString", "coordinates": coords},
        "properties": track_properties(t),
    }


def read_collection(path: Path) -> list[dict[str, Any]]:
    """The features of an existing FeatureCollection file ([] when there is none)."""
    if not path.exists():
        return []
    doc = json.loads(path.read_text())
    if not isinstance(doc, dict) or doc.get("type") != "FeatureCollection" or not isinstance(doc.get("features"), list):
        raise ValueError(f"{path}: not a GeoJSON FeatureCollection")
    return list(doc["features"])


def write_collection(path: Path, features: list[dict[str, Any]], name: str) -> None:
    doc = {"type": "FeatureCollection", "name": name, "features": features}
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=str(path.parent))
    try:
        with os.fdopen(fd, "w") as f:
            json.dump(doc, f, separators=(",", ":"), allow_nan=False)
            f.write("\n")
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    dfd = os.open(str(path.parent), os.O_RDONLY)
    try:
        os.fsync(dfd)
    finally:
        os.close(dfd)
