"""`pothole list / show / export` on a real queue file, as real processes; they only read."""

from __future__ import annotations

import csv
import hashlib
import json
import subprocess
from pathlib import Path

from harness import pothole_cmd

from edge.queue import PotholeRecord, Provenance, Queue

PROV = Provenance("1.0", "cfg", "cal", "", ["fusion"], "gnss", True, "gnss")


def _queue(tmp_path: Path) -> tuple[Path, list[str]]:
    path = tmp_path / "q.sqlite"
    with Queue(path) as q:
        uuids = [
            q.write(
                PotholeRecord(
                    lat_deg=52.0 + i * 1e-4,
                    lon_deg=13.0,
                    position_sigma_m=0.5,
                    first_seen_ns=i,
                    last_seen_ns=i,
                    observations=3,
                    pipelines=["fusion"],
                    drive_id="d",
                    depth_max_m=0.03 + 0.01 * i,
                    severity_fhwa="moderate",
                ),
                [],
                PROV,
                b"jpeg",
            ).uuid
            for i in range(3)
        ]
    return path, uuids


def _run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(pothole_cmd(*args), capture_output=True, text=True, timeout=30)


def test_list_show_export(tmp_path: Path) -> None:
    path, uuids = _queue(tmp_path)
    before = hashlib.sha256(path.read_bytes()).hexdigest()
    r = _run("list", "--queue", str(path))
    assert r.returncode == 0, r.stderr
    assert all(u in r.stdout for u in uuids) and "moderate" in r.stdout
    r = _run("show", "--queue", str(path), uuids[1])
    assert r.returncode == 0, r.stderr
    shown = json.loads(r.stdout)
    assert shown["pothole"]["uuid"] == uuids[1] and shown["outbox"][0]["state"] == "pending"
    assert shown["provenance"][0]["config_hash"] == "cfg" and shown["evidence"][0]["bytes"] == 4
    r = _run("export", "--queue", str(path), "--format", "geojson", "--out", str(tmp_path / "p.geojson"))
    assert r.returncode == 0, r.stderr
    gj = json.loads((tmp_path / "p.geojson").read_text())
    assert [f["id"] for f in gj["features"]] == uuids
    assert gj["features"][0]["geometry"]["coordinates"] == [13.0, 52.0]
    r = _run("export", "--queue", str(path), "--format", "csv", "--out", str(tmp_path / "p.csv"))
    assert r.returncode == 0, r.stderr
    rows = list(csv.DictReader((tmp_path / "p.csv").open()))
    assert [row["uuid"] for row in rows] == uuids and float(rows[2]["depth_max_m"]) == 0.05
    with Queue(path) as q:  # nothing was written by the readers
        assert q.count() == 3
    assert hashlib.sha256(path.read_bytes()).hexdigest() == before


def test_clear_errors(tmp_path: Path) -> None:
    path, _ = _queue(tmp_path)
    r = _run("show", "--queue", str(path), "no-such-uuid")
    assert r.returncode == 1 and "no pothole no-such-uuid" in r.stderr
    r = _run("list", "--queue", str(tmp_path / "absent.sqlite"))
    assert r.returncode == 1 and "absent.sqlite: no such file" in r.stderr
