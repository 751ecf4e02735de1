"""The tracker as the whole system feeds it: observations that arrive before the fix of their instant, and
provisional previews whose final measurement never comes (a real Queue, messages as the bus delivers them)."""

from __future__ import annotations

from pathlib import Path

from tracker_sim import FRAME, fix, observation, speed

from edge.config.schema import TrackerConfig
from edge.queue import Queue
from services.tracking.engine import ProvenanceBase, TrackerEngine

S = 1_000_000_000
V = 13.4
FIX_LATENCY = 6  # ticks of 1/30 s: a fix is delivered 0.2 s after its instant (NMEA at the end of the epoch)


def _engine(queue: Queue) -> TrackerEngine:
    return TrackerEngine(
        TrackerConfig(),
        queue,
        (1.0, 0.0),
        ProvenanceBase("t", "c", "k", ""),
        source="test",
        publish_alert=lambda _a: None,
        publish_pothole=lambda _p: None,
    )


def _drive(
    queue: Queue, make: dict[int, tuple[tuple[float, float], str]], *, fix_north_bias: float = 0.0, fix_at: float = 0.0
) -> TrackerEngine:
    """North at V for 60 m; fixes every 0.1 s, delivered FIX_LATENCY late and carrying a position bias that
    jumps at ``fix_at`` seconds; observations of ``make`` {track_id: (pothole ENU, status)} on arrival."""
    eng = _engine(queue)
    dt = 1 / 30
    pending = []
    for i in range(int(60 / V / dt)):
        t_s = i * dt
        t = int(t_s * S)
        north = V * t_s
        if i % 3 == 0:
            pending.append((i + FIX_LATENCY, fix(t, north + (fix_north_bias if t_s >= fix_at else 0.0), V, i)))
        while pending and pending[0][0] <= i:
            eng.on_fix(pending.pop(0)[1])
        eng.on_speed(speed(t, V, 0.0, i))
        for tid, ((e, n), status) in make.items():
            ahead = n - north
            want = (status == "final" and 1.4 <= ahead < 1.6) or (status != "final" and 9.9 <= ahead < 10.4)
            if want:
                eng.on_observation(observation(t, north, (e, n), track_id=tid, status=status, seq=i))
        eng.tick()
    eng.flush()
    return eng


def test_unconfirmed_previews_are_not_stored_and_confirmed_ones_are(tmp_path: Path) -> None:
    with Queue(str(tmp_path / "q.sqlite"), targets=[]) as q:
        eng = _drive(q, {1: ((0.0, 30.0), "provisional"), 2: ((0.5, 40.0), "provisional")})
        assert q.count() == 0 and eng.counters.extra.get("unconfirmed_previews") == 2
    with Queue(str(tmp_path / "q2.sqlite"), targets=[]) as q:
        eng = _engine(q)
        t = 0
        eng.on_fix(fix(t, 0.0, V))
        for i in range(200):
            t = int(i / 30 * S)
            north = V * i / 30
            eng.on_fix(fix(t, north, V, i))
            eng.on_speed(speed(t, V))
            if 9.9 <= 40.0 - north < 10.4:
                eng.on_observation(
                    observation(t, north, (0.5, 40.0), track_id=2, status="provisional", seq=i, depth=0.09)
                )
            if 1.4 <= 40.0 - north < 1.6:
                eng.on_observation(observation(t, north, (0.5, 40.0), track_id=2, status="final", seq=i))
            eng.tick()
        eng.flush()
        holes = list(q.potholes())
        assert len(holes) == 1 and holes[0].observations >= 2
        # the measurement is the final one's (40 mm), not the preview's from 10 m away (90 mm)
        assert holes[0].depth_max_m is not None and abs(holes[0].depth_max_m - 0.04) < 1e-6


def test_observations_ahead_of_the_newest_fix_are_placed_between_fixes_once_final(tmp_path: Path) -> None:
    """Fixes arrive 0.2 s late, so every observation is first placed by dead reckoning; the fix stream carries
    a 0.8 m northward jump just after the observations (a GNSS bias change). Placed on arrival the record would
    be dead-reckoned; placed again at finalisation it lies between the fixes of its instant, unmoved by the jump."""
    with Queue(str(tmp_path / "q.sqlite"), targets=[]) as q:
        pothole = (0.3, 30.0)
        # the final observation is made at north ~28.5 (t ~2.13 s); the bias starts at 2.3 s
        eng = _drive(q, {1: (pothole, "final")}, fix_north_bias=0.8, fix_at=2.3)
        holes = list(q.potholes())
        assert len(holes) == 1
        e, n, _ = FRAME.to_enu(holes[0].lat_deg, holes[0].lon_deg)
        assert abs(e - pothole[0]) < 0.05 and abs(n - pothole[1]) < 0.05, (e, n)
        assert {r["georef"] for r in q.rows("observations", holes[0].uuid)} == {"gnss"}
        assert eng.counters.placed_dead_reckoning == 0
