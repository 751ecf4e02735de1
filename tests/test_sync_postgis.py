"""`pothole sync --to postgresql://...` against a real PostgreSQL + PostGIS on loopback (tests/pg_server.py)."""

from __future__ import annotations

import random
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path

import pg_server
import pytest
from pg_server import Db
from sync_helpers import (
    REPORT_SQL,
    ROOT,
    assert_reports_match_queue,
    build_queue,
    copy_queue,
    delivered_keys,
    fast_dir,
    outbox_states,
    queue_rows,
    run_sync,
    sync_cmd,
    truth_positions,
)

N_BIG = 10_000
pg_cluster = pg_server.pg_cluster
pg_db = pg_server.pg_db
TARGET_KEY = "postgis"  # the queue is built for this key; tests copy it and enrol their own URL


@pytest.fixture(scope="session")
def big_queue() -> Iterator[Path]:
    """10,000 potholes (200 of them with a second revision, 1 in 50 with evidence), built once."""
    d = fast_dir()
    path = build_queue(d / "big.sqlite", truth_positions(N_BIG, 6.0), [TARGET_KEY], updates=200, evidence_every=50)
    yield path
    import shutil

    shutil.rmtree(d, ignore_errors=True)


def _q(tmp_path: Path, src: Path) -> Path:
    return copy_queue(src, tmp_path / "queue.sqlite")


def test_ten_thousand_synced_twice_identical(pg_db: Db, big_queue: Path, tmp_path: Path) -> None:
    q = _q(tmp_path, big_queue)
    res = run_sync("--to", pg_db.url, "--queue", str(q), "--vehicle", "A", env=pg_db.env)
    assert res.returncode == 0, res.stderr
    first = pg_db.query(REPORT_SQL)
    assert len(first) == N_BIG
    assert_reports_match_queue(first, q, "A")
    assert outbox_states(q, pg_db.url) == {"delivered": N_BIG}
    assert pg_db.query("SELECT count(*), sum(report_count) FROM pothole") == [(N_BIG, N_BIG)]
    assert pg_db.query("SELECT count(*) FROM drive_track") == [(1,)]
    assert pg_db.query("SELECT count(*) FROM pothole_report WHERE evidence_jpeg IS NOT NULL") == [(N_BIG // 50,)]

    # again: nothing left to send, exit 0, nothing changed
    res = run_sync("--to", pg_db.url, "--queue", str(q), "--vehicle", "A", env=pg_db.env)
    assert res.returncode == 0, res.stderr
    assert "nothing to send" in res.stderr
    assert pg_db.query(REPORT_SQL) == first

    # and every record delivered again (the same database under another target key): still identical,
    # updated_at included (the same revision is a no-op upsert)
    again = pg_db.url + "?application_name=resend"
    res = run_sync("--to", again, "--queue", str(q), "--vehicle", "A", env=pg_db.env)
    assert res.returncode == 0, res.stderr
    assert outbox_states(q, again) == {"delivered": N_BIG}
    assert pg_db.query(REPORT_SQL) == first
    assert pg_db.query("SELECT count(*) FROM pothole") == [(N_BIG,)]


def test_sigkill_at_random_moments_then_rerun(pg_db: Db, tmp_path: Path) -> None:
    d = fast_dir()
    n = 5000  # large enough that >= 20 kills land before a sync completes (claims are fast with the outbox index)
    q = build_queue(d / "kill.sqlite", truth_positions(n, 6.0), [pg_db.url], updates=100, tracks=30)
    rng = random.Random(11)
    kills = 0
    progress: set[int] = set()  # delivered counts seen after kills: the kills hit a sync that was working
    args = ["--to", pg_db.url, "--queue", str(q), "--vehicle", "A", "--batch", "10"]
    try:
        while kills < 22:
            proc = subprocess.Popen(sync_cmd(*args), cwd=ROOT, env=pg_db.env, stderr=subprocess.PIPE, text=True)
            before = len(delivered_keys(q, pg_db.url))
            if kills % 4 == 0:  # at any moment: starting up, migrating, claiming
                time.sleep(rng.uniform(0.05, 0.8))
            else:  # once it is delivering, somewhere in the next batches
                deadline = time.monotonic() + 10
                while proc.poll() is None and time.monotonic() < deadline:
                    if len(delivered_keys(q, pg_db.url)) > before:
                        break
                    time.sleep(0.01)
                time.sleep(rng.uniform(0.0, 0.12))
            if proc.poll() is not None:  # it finished before we killed it: done early
                break
            proc.kill()
            proc.wait()
            assert proc.stderr is not None
            proc.stderr.close()
            kills += 1
            progress.add(len(delivered_keys(q, pg_db.url)))
            # nothing marked delivered that the database did not commit
            created = pg_db.query("SELECT to_regclass('pothole_report') IS NOT NULL")[0][0]
            sql = "SELECT uuid::text, revision FROM pothole_report"
            have = {str(u): int(r) for u, r in pg_db.query(sql)} if created else {}  # type: ignore[call-overload]
            for u, r in delivered_keys(q, pg_db.url):
                assert have.get(u, 0) >= r, f"{u} revision {r} marked delivered, not committed in PostGIS"
        assert kills >= 20, f"only {kills} kills before the sync finished: make the queue larger"
        assert len(progress) >= 5, f"the kills rarely hit a working sync: delivered counts {sorted(progress)}"
        res = run_sync(*args, env=pg_db.env)
        assert res.returncode == 0, res.stderr
        rows = pg_db.query(REPORT_SQL)
        assert_reports_match_queue(rows, q, "A")
        states = outbox_states(q, pg_db.url)
        assert set(states) <= {"delivered", "superseded"}, states
        assert pg_db.query("SELECT count(*), sum(report_count), count(DISTINCT report_uuids) FROM pothole") == [
            (n, n, n)
        ]
        assert pg_db.query("SELECT count(*) FROM drive_track") == [(30,)]
    finally:
        import shutil

        shutil.rmtree(d, ignore_errors=True)


def test_file_and_postgis_targets_each_receive_everything(pg_db: Db, tmp_path: Path) -> None:
    gpkg = tmp_path / "out.gpkg"
    file_url = f"file:{gpkg}"
    q = build_queue(tmp_path / "q.sqlite", truth_positions(150), [pg_db.url, file_url], tracks=2)
    res = run_sync("--to", pg_db.url, "--queue", str(q), "--vehicle", "A", env=pg_db.env)
    assert res.returncode == 0, res.stderr
    assert outbox_states(q, pg_db.url) == {"delivered": 150}
    assert outbox_states(q, file_url) == {"pending": 150}  # delivery is per target
    assert outbox_states(q, file_url, "drive_track_outbox") == {"pending": 2}
    res = run_sync("--to", file_url, "--queue", str(q), "--vehicle", "A")
    assert res.returncode == 0, res.stderr
    assert outbox_states(q, file_url) == {"delivered": 150}
    import sqlite3

    with sqlite3.connect(gpkg) as conn:
        assert sorted(r[0] for r in conn.execute("SELECT uuid FROM pothole_report")) == sorted(queue_rows(q))
        assert conn.execute("SELECT count(*) FROM drive_track").fetchone() == (2,)
    assert len(pg_db.query("SELECT 1 FROM pothole_report")) == 150
    assert pg_db.query("SELECT count(*) FROM drive_track") == [(2,)]


def test_newer_revision_updates_the_report_and_its_pothole(pg_db: Db, tmp_path: Path) -> None:
    from sync_helpers import provenance, record

    from edge.queue import Queue

    q = build_queue(tmp_path / "q.sqlite", truth_positions(5), [pg_db.url])
    assert run_sync("--to", pg_db.url, "--queue", str(q), "--vehicle", "A", env=pg_db.env).returncode == 0
    uuid = sorted(queue_rows(q))[0]
    with Queue(q, targets=[pg_db.url]) as queue:
        p = queue.get(uuid)
        assert p is not None
        rec = record(7, p.lat_deg, p.lon_deg, random.Random(3), drive="drive-9")
        rec.uuid = uuid
        rec.depth_max_m = 0.077
        queue.write(rec, [], provenance())
    assert run_sync("--to", pg_db.url, "--queue", str(q), "--vehicle", "A", env=pg_db.env).returncode == 0
    assert_reports_match_queue(pg_db.query(REPORT_SQL), q, "A")
    assert pg_db.query("SELECT revision, depth_max_m FROM pothole_report WHERE uuid = %s", (uuid,)) == [(2, 0.077)]
    assert pg_db.query("SELECT depth_max_m, observations > 0 FROM pothole WHERE %s = ANY(report_uuids)", (uuid,)) == [
        (0.077, True)
    ]
    assert pg_db.query("SELECT count(*) FROM pothole") == [(5,)]


def test_schema_newer_than_software_is_refused(pg_db: Db, tmp_path: Path) -> None:
    q = build_queue(tmp_path / "q.sqlite", truth_positions(3), [pg_db.url])
    assert run_sync("--to", pg_db.url, "--queue", str(q), "--vehicle", "A", env=pg_db.env).returncode == 0
    pg_db.query("UPDATE pothole_sync_schema SET version = 99 RETURNING version")
    q2 = build_queue(tmp_path / "q2.sqlite", truth_positions(3, 40.0), [pg_db.url], seed=5)
    res = run_sync("--to", pg_db.url, "--queue", str(q2), "--vehicle", "B", env=pg_db.env)
    assert res.returncode == 5, res.stderr
    assert "version 99" in res.stderr
    assert outbox_states(q2, pg_db.url) == {"pending": 3}


def test_least_privilege_role(pg_db: Db, tmp_path: Path) -> None:
    """docs/sync.md's GRANTs for a role that only syncs into an existing schema are enough."""
    q = build_queue(tmp_path / "q.sqlite", truth_positions(4), [pg_db.url])
    assert run_sync("--to", pg_db.url, "--queue", str(q), "--vehicle", "A", env=pg_db.env).returncode == 0
    with pg_db.cluster.admin(pg_db.name) as conn:
        conn.execute("DROP ROLE IF EXISTS uploader")
        conn.execute("CREATE ROLE uploader LOGIN PASSWORD 'up'")
        block = (ROOT / "docs" / "sync.md").read_text().split("```sql")[1].split("```")[0]
        for chunk in block.split(";"):
            sql = "\n".join(ln for ln in chunk.splitlines() if not ln.strip().startswith("--")).strip()
            if "uploader" in sql and not sql.upper().startswith("CREATE ROLE"):
                conn.execute(sql.replace(":dbname", f'"{pg_db.name}"'))  # type: ignore[arg-type]
    url = pg_db.cluster.url(pg_db.name, "uploader")
    q2 = build_queue(tmp_path / "q2.sqlite", truth_positions(4), [url], seed=9, noise_m=0.2)
    res = run_sync("--to", url, "--queue", str(q2), "--vehicle", "B", env={**pg_db.env, "PGPASSWORD": "up"})
    assert res.returncode == 0, res.stderr
    assert pg_db.query("SELECT count(*), sum(report_count) FROM pothole") == [(4, 8)]
    # and it cannot do more than that
    import psycopg

    with psycopg.connect(url, password="up") as conn, pytest.raises(psycopg.errors.InsufficientPrivilege):
        conn.execute("DROP TABLE pothole_report")
