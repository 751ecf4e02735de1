"""Server down, wrong password, connection cut mid-batch: a clear error, nothing marked delivered that the
database did not commit, and a later run completes."""

from __future__ import annotations

import shutil
import subprocess
import threading
import time
from pathlib import Path

import pg_server
from pg_server import Db
from sync_helpers import (
    REPORT_SQL,
    ROOT,
    assert_reports_match_queue,
    build_queue,
    delivered_keys,
    fast_dir,
    outbox_states,
    run_sync,
    sync_cmd,
    truth_positions,
)

pg_cluster = pg_server.pg_cluster
pg_db = pg_server.pg_db

FAST_RETRY = ["--backoff", "0.02"]


def _committed(db: Db) -> dict[str, int]:
    if not db.query("SELECT to_regclass('pothole_report') IS NOT NULL")[0][0]:
        return {}
    return {str(u): int(r) for u, r in db.query("SELECT uuid::text, revision FROM pothole_report")}  # type: ignore[call-overload]


def _nothing_uncommitted_marked(db: Db, q: Path) -> int:
    have = _committed(db)
    marked = delivered_keys(q, db.url)
    for u, r in marked:
        assert have.get(u, 0) >= r, f"{u} revision {r} marked delivered but not committed"
    return len(marked)


def test_server_down_then_back(pg_db: Db, tmp_path: Path) -> None:
    q = build_queue(tmp_path / "q.sqlite", truth_positions(50), [pg_db.url])
    args = ["--to", pg_db.url, "--queue", str(q), "--vehicle", "A", "--retries", "2", *FAST_RETRY]
    pg_db.cluster.pause()
    try:
        res = run_sync(*args, env=pg_db.env)
    finally:
        pg_db.cluster.resume()
    assert res.returncode == 4, res.stderr
    assert "cannot connect to" in res.stderr and "retrying" in res.stderr
    assert outbox_states(q, pg_db.url) == {"pending": 50}
    res = run_sync(*args, env=pg_db.env)
    assert res.returncode == 0, res.stderr
    assert_reports_match_queue(pg_db.query(REPORT_SQL), q, "A")


def test_wrong_password_is_refused_without_retrying(pg_db: Db, tmp_path: Path) -> None:
    q = build_queue(tmp_path / "q.sqlite", truth_positions(20), [pg_db.url])
    args = ["--to", pg_db.url, "--queue", str(q), "--vehicle", "A", "--retries", "3", *FAST_RETRY]
    res = run_sync(*args, env={**pg_db.env, "PGPASSWORD": "wrong"})
    assert res.returncode == 5, res.stderr
    assert "password authentication failed" in res.stderr
    assert "retrying" not in res.stderr
    assert "wrong" not in res.stderr  # the password is never logged
    assert outbox_states(q, pg_db.url) == {"pending": 20}
    res = run_sync(*args, env=pg_db.env)
    assert res.returncode == 0, res.stderr
    assert_reports_match_queue(pg_db.query(REPORT_SQL), q, "A")


def _terminator(db: Db, times: int, stop: threading.Event) -> list[int]:
    """pg_terminate_backend the sync's connection ``times`` times, once it has committed something."""
    done: list[int] = []
    while len(done) < times and not stop.is_set():
        n = len(_committed(db))
        pids = db.query("SELECT pid FROM pg_stat_activity WHERE application_name = 'pothole-sync'")
        if n > len(done) * 200 and pids:
            for (pid,) in pids:
                db.query("SELECT pg_terminate_backend(%s)", (pid,))
            done.append(n)
        time.sleep(0.03)
    return done


def test_connection_cut_mid_run(pg_db: Db) -> None:
    d = fast_dir()
    try:
        _cut_mid_run(pg_db, build_queue(d / "cut.sqlite", truth_positions(3000, 6.0), [pg_db.url]))
    finally:
        shutil.rmtree(d, ignore_errors=True)


def _cut_mid_run(pg_db: Db, q: Path) -> None:
    base = ["--to", pg_db.url, "--queue", str(q), "--vehicle", "A", "--batch", "20", *FAST_RETRY]

    # no retries: the first cut ends the run with exit 4, having marked only what was committed
    stop = threading.Event()
    cuts: list[int] = []
    t = threading.Thread(target=lambda: cuts.extend(_terminator(pg_db, 1, stop)))
    t.start()
    res = run_sync(*base, "--retries", "0", env=pg_db.env)
    stop.set()
    t.join()
    assert cuts, "the test never cut the connection"
    assert res.returncode == 4, res.stderr
    assert "terminat" in res.stderr or "closed" in res.stderr, res.stderr
    marked = _nothing_uncommitted_marked(pg_db, q)
    assert 0 < marked < 3000

    # with retries: cut 5 more times, the run reconnects and finishes
    stop = threading.Event()
    cuts = []
    t = threading.Thread(target=lambda: cuts.extend(_terminator(pg_db, 5, stop)))
    proc = subprocess.Popen(
        sync_cmd(*base, "--retries", "10"), cwd=ROOT, env=pg_db.env, stderr=subprocess.PIPE, text=True
    )
    t.start()
    _out, err = proc.communicate(timeout=120)
    stop.set()
    t.join()
    assert proc.returncode == 0, err
    assert len(cuts) >= 2, f"only {len(cuts)} cuts landed"
    assert "not delivered" in err
    assert_reports_match_queue(pg_db.query(REPORT_SQL), q, "A")
    assert outbox_states(q, pg_db.url) == {"delivered": 3000}
    assert pg_db.query("SELECT count(*) FROM pothole") == [(3000,)]
