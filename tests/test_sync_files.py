"""`pothole sync --to file:PATH.gpkg | file:PATH.geojson`: outputs a standard reader (ogrinfo, gdal-bin) opens
with CRS EPSG:4326 and the documented fields; idempotent; per-target delivery; usage errors."""

from __future__ import annotations

import json
import shutil
import sqlite3
import subprocess
from pathlib import Path

import pytest
from pg_server import ensure_postgres
from sync_helpers import build_queue, outbox_states, queue_rows, run_sync, truth_positions

from edge.queue import Queue
from tools.sync.gpkg import parse_gp_point
from tools.sync.records import REPORT_FIELDS, TRACK_FIELDS


@pytest.fixture(scope="module")
def ogrinfo() -> str:
    if shutil.which("ogrinfo") is None:
        ensure_postgres()  # installs gdal-bin with PostgreSQL/PostGIS (or fails in CI / skips)
    path = shutil.which("ogrinfo")
    assert path, "ogrinfo missing after install-postgis.sh"
    return path


def _ogr(ogrinfo: str, path: Path, layer: str) -> str:
    res = subprocess.run([ogrinfo, "-ro", "-so", str(path), layer], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    assert "ERROR" not in res.stderr, res.stderr
    return res.stdout


def _assert_layer(info: str, geometry: str, count: int, fields: list[str]) -> None:
    assert f"Geometry: {geometry}" in info, info
    assert f"Feature Count: {count}" in info, info
    assert 'ID["EPSG",4326]' in info, info
    for f in fields:
        assert f"\n{f}: " in info, f"field {f} missing:\n{info}"


def test_geopackage_opens_in_ogrinfo_with_all_fields(tmp_path: Path, ogrinfo: str) -> None:
    out = tmp_path / "out.gpkg"
    q = build_queue(tmp_path / "q.sqlite", truth_positions(40), ["file"], tracks=3, evidence_every=4, updates=5)
    res = run_sync("--to", f"file:{out}", "--queue", str(q), "--vehicle", "A")
    assert res.returncode == 0, res.stderr
    _assert_layer(_ogr(ogrinfo, out, "pothole_report"), "Point", 40, [*REPORT_FIELDS, "evidence_jpeg"])
    _assert_layer(_ogr(ogrinfo, out, "drive_track"), "Line String", 3, list(TRACK_FIELDS))
    want = queue_rows(q)
    with Queue(q, readonly=True) as queue:
        evidence = {u: queue.evidence(u) for u in want}
    with sqlite3.connect(out) as conn:
        assert conn.execute("PRAGMA application_id").fetchone() == (0x47504B47,)
        rows = conn.execute(
            "SELECT uuid, revision, geom, depth_max_m, first_seen_ns, evidence_jpeg FROM pothole_report"
        )
        for uuid, rev, geom, depth, first, jpeg in rows:
            p = want[uuid]
            assert (rev, depth, first) == (p.revision, p.depth_max_m, p.first_seen_ns)
            assert parse_gp_point(geom) == (p.lon_deg, p.lat_deg)
            assert jpeg == evidence[uuid]
        assert conn.execute("SELECT count(*) FROM pothole_report WHERE evidence_jpeg IS NOT NULL").fetchone() == (10,)
        assert conn.execute("SELECT count(*) FROM pothole_report WHERE revision = 2").fetchone() == (5,)
    # the tracker queued for 'file' (the embedded default), not for this URL: that one is untouched
    assert outbox_states(q, "file") == {"pending": 40, "superseded": 5}


def test_default_file_target_and_idempotent_resync(tmp_path: Path, ogrinfo: str) -> None:
    q = build_queue(tmp_path / "q.sqlite", truth_positions(30), ["file"])
    res = run_sync("--queue", str(q), "--vehicle", "A")  # no --to, no [[sync.targets]]: 'file'
    assert res.returncode == 0, res.stderr
    out = q.with_suffix(".gpkg")
    assert outbox_states(q, "file") == {"delivered": 30}
    before = out.read_bytes()
    res = run_sync("--queue", str(q), "--vehicle", "A")
    assert res.returncode == 0 and "nothing to send" in res.stderr
    assert out.read_bytes() == before
    _assert_layer(_ogr(ogrinfo, out, "pothole_report"), "Point", 30, list(REPORT_FIELDS))


def test_geojson_is_rfc7946_and_opens_in_ogrinfo(tmp_path: Path, ogrinfo: str) -> None:
    out = tmp_path / "out.geojson"
    q = build_queue(tmp_path / "q.sqlite", truth_positions(25), ["file"], tracks=2)
    res = run_sync("--to", f"file:{out}", "--queue", str(q), "--vehicle", "A")
    assert res.returncode == 0, res.stderr
    doc = json.loads(out.read_text())
    assert doc["type"] == "FeatureCollection" and "crs" not in doc
    want = queue_rows(q)
    assert {f["id"] for f in doc["features"]} == set(want)
    for f in doc["features"]:
        p = want[f["id"]]
        assert f["geometry"] == {"type": "Point", "coordinates": [p.lon_deg, p.lat_deg]}
        assert list(f["properties"]) == list(REPORT_FIELDS)
        assert f["properties"]["vehicle"] == "A" and f["properties"]["revision"] == p.revision
    _assert_layer(_ogr(ogrinfo, out, "pothole_report"), "Point", 25, list(REPORT_FIELDS))
    tracks = tmp_path / "out.tracks.geojson"
    _assert_layer(_ogr(ogrinfo, tracks, "drive_track"), "Line String", 2, list(TRACK_FIELDS))
    assert not list(tmp_path.glob(".out.geojson.*"))  # no temporary file left

    # a second pass updates one record: the file holds the newer revision, still 25 features
    from sync_helpers import provenance, record

    uuid = sorted(want)[0]
    with Queue(q, targets=["file"]) as queue:
        p = want[uuid]
        import random

        rec = record(3, p.lat_deg, p.lon_deg, random.Random(1))
        rec.uuid = uuid
        queue.write(rec, [], provenance())
    assert run_sync("--to", f"file:{out}", "--queue", str(q), "--vehicle", "A").returncode == 0
    doc = json.loads(out.read_text())
    assert len(doc["features"]) == 25
    assert next(f for f in doc["features"] if f["id"] == uuid)["properties"]["revision"] == 2


def test_refuses_to_overwrite_what_is_not_its_format(tmp_path: Path) -> None:
    q = build_queue(tmp_path / "q.sqlite", truth_positions(3), ["file"])
    other = tmp_path / "other.gpkg"
    with sqlite3.connect(other) as conn:
        conn.execute("CREATE TABLE precious (x)")
    res = run_sync("--to", f"file:{other}", "--queue", str(q), "--vehicle", "A")
    assert res.returncode == 5 and "not a GeoPackage" in res.stderr, res.stderr
    bad = tmp_path / "bad.geojson"
    bad.write_text('{"type": "Point"}')
    res = run_sync("--to", f"file:{bad}", "--queue", str(q), "--vehicle", "A")
    assert res.returncode == 5 and "not a GeoJSON FeatureCollection" in res.stderr, res.stderr
    assert bad.read_text() == '{"type": "Point"}'
    assert outbox_states(q, f"file:{bad}") == {"pending": 3}


def test_usage_errors_and_dry_run(tmp_path: Path) -> None:
    q = build_queue(tmp_path / "q.sqlite", truth_positions(7), ["file"], tracks=2)
    res = run_sync("--to", "ftp://x", "--queue", str(q))
    assert res.returncode == 2 and "not a sync target" in res.stderr
    res = run_sync("--to", "file:x.shp", "--queue", str(q))
    assert res.returncode == 2 and ".gpkg or .geojson" in res.stderr
    res = run_sync("--queue", str(tmp_path / "missing.sqlite"), "--dry-run")
    assert res.returncode == 3 and "no such file" in res.stderr
    before = q.read_bytes()
    res = run_sync("--to", f"file:{tmp_path / 'x.gpkg'}", "--to", "file", "--queue", str(q), "--dry-run")
    assert res.returncode == 0, res.stderr
    rows = [json.loads(line) for line in res.stdout.splitlines()]
    assert [(r["reports"], r["drive_tracks"]) for r in rows] == [(7, 2), (7, 2)]
    assert not (tmp_path / "x.gpkg").exists() and q.read_bytes() == before
