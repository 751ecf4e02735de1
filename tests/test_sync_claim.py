"""The outbox protocol of tools/sync/claim.py and the per-target lock, on a real queue file."""

from __future__ import annotations

import random
import time
from pathlib import Path

import pytest
from sync_helpers import build_queue, outbox_states, run_sync, truth_positions

from edge.queue import Queue
from tools.sync.claim import REPORTS, TRACKS, Backoff, Claims
from tools.sync.lock import TargetLock


def test_claim_lease_expiry_deliver_fail(tmp_path: Path) -> None:
    q = build_queue(tmp_path / "q.sqlite", truth_positions(10), ["t"], tracks=2)
    with Queue(q) as queue:
        c = Claims(queue.conn, "t", REPORTS, lease_s=0.2)
        first = c.claim(4)
        assert len(first) == 4 and c.claimable() == 6
        second = c.claim(100)
        assert len(second) == 6 and not set(first) & set(second) and c.claim(5) == []
        c.delivered(first)
        c.failed(second[:2], "boom", retry_at_ns=time.time_ns() + 10**12)
        time.sleep(0.25)  # the other 4 leases expire: claimable again; the failed ones not before their time
        again = c.claim(100)
        assert sorted(again) == sorted(second[2:])
        assert c.counts() == {"delivered": 4, "failed": 2, "leased": 4}
        row = queue.conn.execute(
            "SELECT attempts, last_error FROM outbox WHERE target = 't' AND pothole_uuid = ?", (second[0][0],)
        ).fetchone()
        assert tuple(row) == (1, "boom")
        assert c.recover() == 6 and len(c.claim(100)) == 6  # a lock holder reclaims everything at once
        t = Claims(queue.conn, "t", TRACKS, lease_s=60)
        assert len(t.claim(10)) == 2


def test_enrol_a_new_target_supersedes_older_rows(tmp_path: Path) -> None:
    q = build_queue(tmp_path / "q.sqlite", truth_positions(6), ["t"], updates=2)
    with Queue(q) as queue:
        c = Claims(queue.conn, "adhoc", REPORTS, lease_s=60)
        assert c.pending_to_enrol() == 6
        assert c.enrol() == 6 and c.enrol() == 0
        assert {r for _u, r in c.claim(100)} == {1, 2}
    assert outbox_states(q, "t") == {"pending": 8 - 2, "superseded": 2}


def test_backoff_is_jittered_and_capped() -> None:
    b = Backoff(1.0, cap_s=8.0, rng=random.Random(0))
    for attempt, top in ((1, 1.0), (2, 2.0), (3, 4.0), (4, 8.0), (9, 8.0)):
        ds = [b.delay(attempt) for _ in range(200)]
        assert all(top / 2 <= d <= top for d in ds)
        assert max(ds) - min(ds) > top / 4  # actually jittered


def test_second_sync_of_same_target_exits_6(tmp_path: Path) -> None:
    q = build_queue(tmp_path / "q.sqlite", truth_positions(3), ["file"])
    with TargetLock(q, "file"):
        res = run_sync("--queue", str(q), "--vehicle", "A")
    assert res.returncode == 6 and "another sync" in res.stderr, res.stderr
    assert outbox_states(q, "file") == {"pending": 3}
    assert run_sync("--queue", str(q), "--vehicle", "A").returncode == 0


def test_config_check_refuses_a_password_in_a_sync_url(tmp_path: Path) -> None:
    from harness import make_config

    from edge.config import ConfigError

    def patch(raw: dict[str, object]) -> None:
        raw.setdefault("sync", {})["targets"] = [  # type: ignore[index]
            {"url": "postgresql://sync:secret@db.example/roads"},
            {"url": "ftp://x"},
            {"url": "file:/tmp/ok.gpkg", "batch": 0},
        ]

    with pytest.raises(ConfigError) as err:
        make_config(tmp_path, patch)
    text = str(err.value)
    assert "sync.targets[0].url" in text and "password" in text and "secret" not in text
    assert "sync.targets[1].url" in text and "sync.targets[2].batch" in text


def test_progress_bar_only_on_a_terminal(caplog: pytest.LogCaptureFixture) -> None:
    import io
    import logging
    import os
    import pty

    from tools.sync.progress import Progress

    master, slave = pty.openpty()
    with os.fdopen(slave, "w") as tty:
        p = Progress("t", 10, stream=tty)
        p.advance(5)
        p.finish()
    seen = os.read(master, 4096).decode()
    os.close(master)
    assert "[###############---------------] 5/10" in seen and "\r" in seen
    plain = io.StringIO()
    with caplog.at_level(logging.INFO, logger="tools.sync"):
        p = Progress("t", 10, stream=plain, interval_s=0.0)
        p.advance(3)
    assert plain.getvalue() == ""  # never a bar into a file or journal
    assert "t: 3/10 sent" in caplog.text
