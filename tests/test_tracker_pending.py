"""Writes the queue cannot take (full: a real SQLite file at its max_page_count) wait in memory and are stored,
in order, once it can; health says degraded meanwhile (services/tracking/pending.py; the engine sets the state)."""

from __future__ import annotations

from pathlib import Path

from tracker_sim import fix, observation, speed

from edge.config.schema import TrackerConfig
from edge.health import HealthTracker
from edge.messages import Pothole
from edge.queue import DriveTrack, Queue
from services.tracking.engine import ProvenanceBase, TrackerEngine
from services.tracking.pending import PendingWrites

S = 1_000_000_000
V = 13.4


def _full(queue: Queue) -> None:
    """Cap the file at the pages it has: the next write that needs a page is refused as full."""
    pages = int(queue.conn.execute("PRAGMA page_count").fetchone()[0])
    page = int(queue.conn.execute("PRAGMA page_size").fetchone()[0])
    queue.set_max_db_bytes(pages * page)


def test_records_wait_while_the_queue_is_full_and_are_stored_when_it_has_room(tmp_path: Path) -> None:
    holes: list[Pothole] = []
    health = HealthTracker()
    q = Queue(tmp_path / "q.sqlite")
    _full(q)
    eng = TrackerEngine(
        TrackerConfig(),
        q,
        (1.0, 0.0),
        ProvenanceBase("t", "c", "k", ""),
        source="test",
        publish_alert=lambda _a: None,
        publish_pothole=holes.append,
        health=health,
    )
    potholes = [(0.3, 30.0), (-0.5, 45.0)]
    dt = 1 / 30
    for i in range(int(110 / V / dt)):
        t = int(i * dt * S)
        north = V * i * dt
        eng.on_fix(fix(t, north, V, i))
        eng.on_speed(speed(t, V, 0.0, i))
        for k, (e, n) in enumerate(potholes):
            if 4.0 <= n - north <= 20.0:
                status = "final" if n - north < 5 else "provisional"
                eng.on_observation(observation(t, north, (e, n), track_id=k + 1, seq=i, status=status))
        eng.tick()
    # both passed and finalised, neither stored: kept in memory, health degraded, nothing published
    assert q.count() == 0 and not holes
    assert eng.counters.pending_writes >= 2 and eng.counters.stored == 0
    assert health.state == "degraded" and "queue_full" in health.last_error
    waiting = [w.describe for w in eng.writes.waiting]
    assert waiting[:2] == ["record of track 1", "record of track 2"]
    q.set_max_db_bytes(0)  # room again: the stop retries every waiting write once more
    eng.flush()
    assert q.count() == 2 and eng.counters.stored == 2 and eng.counters.pending_writes == 0
    assert [h.status for h in holes] == ["stored", "stored"] and holes[0].last_seen_ns < holes[1].last_seen_ns
    assert health.state == "ok"
    q.close()


def test_a_retry_waits_its_turn_and_stops_at_the_first_that_fails_again(tmp_path: Path) -> None:
    health = HealthTracker()
    done: list[str] = []
    with Queue(tmp_path / "q.sqlite") as q:
        _full(q)
        w = PendingWrites(health)

        def track(name: str) -> None:
            q.add_drive_track(DriveTrack(name, [(i, 52.0 + i * 1e-5, 13.0) for i in range(400)], 4.0))
            done.append(name)

        w.submit("first", lambda: track("a"))
        w.submit("second", lambda: track("b"))
        assert len(w) == 2 and not done and w.full
        q.set_max_db_bytes(0)
        w.retry()  # tried just now: not yet
        assert len(w) == 2 and not done
        w.retry_now()
        assert len(w) == 0 and done == ["a", "b"] and not w.full and health.errors["queue_full"] == 2
