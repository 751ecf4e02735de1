"""The queue: schema, one-transaction writes, updates, not-seen passes, spatial look-ups, disk full."""

from __future__ import annotations

import os
import sqlite3
from pathlib import Path

import pytest

from edge.queue import ObservationRow, PotholeRecord, Provenance, Queue, QueueError, QueueFullError
from edge.queue.schema import SCHEMA_VERSION

PROV = Provenance("1.0", "cfghash", "calhash", "", ["fusion"], "gnss", True, "gnss")


def rec(lat: float, lon: float = 13.0, uuid: str | None = None, depth: float = 0.03) -> PotholeRecord:
    return PotholeRecord(
        lat_deg=lat,
        lon_deg=lon,
        position_sigma_m=0.4,
        first_seen_ns=10,
        last_seen_ns=20,
        observations=4,
        pipelines=["fusion"],
        drive_id="drive-1",
        uuid=uuid,
        depth_max_m=depth,
        severity_fhwa="moderate",
    )


def obs(lat: float) -> ObservationRow:
    return ObservationRow(15, "fusion", "profile", "final", 7, lat, 13.0, 0.4, "gnss", depth_max_m=0.03)


def test_open_asserts_durable_pragmas_and_schema(tmp_path: Path) -> None:
    with Queue(tmp_path / "q.sqlite", targets=["file", "postgresql://x"]) as q:
        p = q.pragmas()
        assert p["journal_mode"] == "wal" and p["synchronous"] == 2 and p["user_version"] == SCHEMA_VERSION
        assert p["spatial_index"] in ("rtree", "latlon")
        tables = {r[0] for r in q.conn.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
        assert {
            "potholes",
            "observations",
            "measurements",
            "evidence",
            "provenance",
            "outbox",
            "drive_tracks",
        } <= tables
    # reopening migrates nothing and keeps the version; a newer schema is refused with the path named
    conn = sqlite3.connect(tmp_path / "q.sqlite")
    conn.execute(f"PRAGMA user_version = {SCHEMA_VERSION + 1}")
    conn.close()
    with pytest.raises(QueueError, match=r"q\.sqlite.*newer"):
        Queue(tmp_path / "q.sqlite")


def test_record_outbox_provenance_evidence_in_one_write(tmp_path: Path) -> None:
    with Queue(tmp_path / "q.sqlite", targets=["file", "postgresql://x"]) as q:
        r = q.write(rec(52.0), [obs(52.0)] * 3, PROV, evidence_jpeg=b"\xff\xd8jpeg")
        assert r.created and r.revision == 1 and r.evidence_stored
        out = q.rows("outbox", r.uuid)
        assert sorted(o["target"] for o in out) == ["file", "postgresql://x"]
        assert all(o["state"] == "pending" and o["attempts"] == 0 for o in out)
        assert q.rows("provenance", r.uuid)[0]["config_hash"] == "cfghash"
        assert len(q.rows("observations", r.uuid)) == 3
        assert q.evidence(r.uuid) == b"\xff\xd8jpeg"
        # an update is a new revision of the same record; the old pending outbox rows are superseded
        r2 = q.write(rec(52.0, uuid=r.uuid, depth=0.06), [obs(52.0)], PROV)
        assert r2.uuid == r.uuid and r2.revision == 2 and not r2.created
        assert q.count() == 1
        p = q.get(r.uuid)
        assert p is not None and p.observations == 8 and p.passes_seen == 2 and p.depth_max_m == 0.06
        states = {(o["target"], o["revision"]): o["state"] for o in q.rows("outbox", r.uuid)}
        assert states[("file", 1)] == "superseded" and states[("file", 2)] == "pending"
        assert [m["depth_max_m"] for m in q.rows("measurements", r.uuid)] == [0.03, 0.06]


def test_failed_write_leaves_nothing(tmp_path: Path) -> None:
    with Queue(tmp_path / "q.sqlite") as q:
        bad = ObservationRow(1, "fusion", "profile", "final", 1, 52.0, 13.0, 0.4, "gnss")
        bad.lat_deg = None  # type: ignore[assignment]
        q.conn.execute(
            "CREATE TRIGGER no_null BEFORE INSERT ON observations WHEN new.lat_deg IS NULL "
            "BEGIN SELECT RAISE(ABORT, 'lat missing'); END"
        )
        with pytest.raises(QueueError, match="lat missing"):
            q.write(rec(52.0), [bad], PROV)
        assert q.count() == 0
        assert q.conn.execute("SELECT count(*) FROM outbox").fetchone()[0] == 0


def test_not_seen_passes_mark_possibly_repaired(tmp_path: Path) -> None:
    with Queue(tmp_path / "q.sqlite") as q:
        r = q.write(rec(52.0), [], PROV)
        assert q.record_not_seen(r.uuid, 30, "drive-2", 2, PROV).status == "active"
        assert q.record_not_seen(r.uuid, 40, "drive-3", 2, PROV).status == "possibly_repaired"
        p = q.get(r.uuid)
        assert p is not None and p.passes_not_seen == 2 and p.not_seen_streak == 2
        assert [m["seen"] for m in q.rows("measurements", r.uuid)] == [1, 0, 0]
        q.write(rec(52.0, uuid=r.uuid), [], PROV)  # seen again: active, streak reset
        p = q.get(r.uuid)
        assert p is not None and p.status == "active" and p.not_seen_streak == 0


@pytest.mark.parametrize("rtree", [True, False])
def test_nearby(tmp_path: Path, rtree: bool) -> None:
    with Queue(tmp_path / "q.sqlite", use_rtree=rtree) as q:
        assert q.spatial.kind == ("rtree" if rtree else "latlon")
        a = q.write(rec(52.0), [], PROV).uuid
        b = q.write(rec(52.0 + 2e-5), [], PROV).uuid  # 2.2 m north
        q.write(rec(52.01), [], PROV)  # 1.1 km away
        assert [p.uuid for p in q.nearby(52.0, 13.0, 1.0)] == [a]
        assert [p.uuid for p in q.nearby(52.0, 13.0, 5.0)] == [a, b]


def test_readonly_refuses_writes(tmp_path: Path) -> None:
    Queue(tmp_path / "q.sqlite").close()
    with Queue(tmp_path / "q.sqlite", readonly=True) as q, pytest.raises(QueueError, match="read-only"):
        q.write(rec(52.0), [], PROV)
    with pytest.raises(QueueError, match="no such file"):
        Queue(tmp_path / "absent.sqlite", readonly=True)


def test_disk_full_sheds_synced_evidence_first_keeps_records_and_recovers(tmp_path: Path) -> None:
    q = Queue(tmp_path / "q.sqlite", max_db_bytes=400 * 1024)
    stored: list[str] = []
    full = None
    for i in range(400):
        try:
            stored.append(q.write(rec(52.0 + i * 1e-4), [obs(52.0)], PROV, evidence_jpeg=os.urandom(20_000)).uuid)
        except QueueFullError as exc:
            full = exc
            break
        if i == 5:  # the first records reach every target: their evidence may go under pressure
            q.conn.execute("UPDATE outbox SET state = 'delivered', delivered_at_ns = 1")
    assert full is not None and "full" in str(full)
    assert q.evidence_skipped > 0  # records went in without their evidence before any was refused
    # synced records' evidence went first; every unsynced record kept its evidence if it was stored with it
    for u in stored[:6]:
        assert q.evidence(u) is None
    assert all(q.get(u) is not None for u in stored)
    assert q.integrity_check() == "ok"
    # space returns: the same queue stores again, nothing stored before was lost
    q.set_max_db_bytes(0)
    r = q.write(rec(53.0), [obs(53.0)], PROV, evidence_jpeg=b"jpeg")
    assert r.evidence_stored and q.count() == len(stored) + 1
    q.close()


def test_evidence_budget_never_deletes_unsynced(tmp_path: Path) -> None:
    with Queue(tmp_path / "q.sqlite", evidence_max_bytes=50_000) as q:
        ids = [q.write(rec(52.0 + i * 1e-4), [], PROV, evidence_jpeg=b"x" * 20_000) for i in range(4)]
        assert [r.evidence_stored for r in ids] == [True, True, False, False]
        q.conn.execute(f"UPDATE outbox SET state = 'delivered' WHERE pothole_uuid = '{ids[0].uuid}'")
        r = q.write(rec(53.0), [], PROV, evidence_jpeg=b"y" * 20_000)
        assert r.evidence_stored and q.evidence(ids[0].uuid) is None and q.evidence(ids[1].uuid) is not None
