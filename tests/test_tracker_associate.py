"""Association and records through the tracker engine (a real Queue; messages built as the bus delivers them)."""

from __future__ import annotations

from pathlib import Path

from tracker_sim import fix, observation, speed

from edge.config.schema import TrackerConfig
from edge.messages import Alert, Pothole
from edge.queue import Queue
from services.tracking.engine import ProvenanceBase, TrackerEngine

S = 1_000_000_000
V = 13.4  # 30 mph


def drive(
    queue: Queue,
    potholes: list[tuple[float, float]],
    *,
    skip: set[int] = frozenset(),  # type: ignore[assignment]
    t0: int = 0,
    outage: tuple[float, float] | None = None,
) -> tuple[TrackerEngine, list[Alert], list[Pothole]]:
    """Drive north from n=0 to n=80 at V; every 1/30 s each pothole 4-20 m ahead is observed (fusion)."""
    alerts: list[Alert] = []
    holes: list[Pothole] = []
    eng = TrackerEngine(
        TrackerConfig(),
        queue,
        (1.0, 0.0),
        ProvenanceBase("t", "c", "k", ""),
        source="test",
        publish_alert=alerts.append,
        publish_pothole=holes.append,
    )
    dt = 1 / 30
    steps = int(80 / V / dt)
    for i in range(steps):
        t_s = i * dt
        t = t0 + int(t_s * S)
        north = V * t_s
        if outage is None or not (outage[0] <= t_s < outage[1]):
            eng.on_fix(fix(t, north, V, i))
        eng.on_speed(speed(t, V, 0.0, i))
        for k, (e, n) in enumerate(potholes):
            if k not in skip and 4.0 <= n - north <= 20.0:
                eng.on_observation(
                    observation(
                        t,
                        north,
                        (e, n),
                        track_id=k + 1,
                        seq=i,
                        sigma=0.05,
                        status="final" if n - north < 5 else "provisional",
                    )
                )
        eng.tick()
    eng.flush()
    return eng, alerts, holes


def test_thirty_observations_one_record_and_second_pass_updates(tmp_path: Path) -> None:
    with Queue(tmp_path / "q.sqlite") as q:
        _eng, alerts, holes = drive(q, [(0.3, 40.0)])
        assert q.count() == 1
        p = next(q.potholes())
        assert p.observations >= 30 and p.depth_max_m is not None and abs(p.depth_max_m - 0.04) < 1e-6
        assert p.severity_fhwa == "moderate"
        assert [h.status for h in holes] == ["stored"]
        assert any(a.kind == "new" and a.severity == "moderate" for a in alerts)
        assert sum(a.kind == "new" for a in alerts) == 1  # once per track, not per observation
        # the second drive updates the same record (and announces it as known before the sensors see it)
        _eng2, alerts2, holes2 = drive(q, [(0.3, 40.0)], t0=3600 * S)
        assert q.count() == 1 and [h.status for h in holes2] == ["updated"]
        p2 = q.get(p.uuid)
        assert p2 is not None and p2.passes_seen == 2 and p2.observations > p.observations
        known = [a for a in alerts2 if a.kind == "known"]
        assert known and known[0].uuid == p.uuid and known[0].distance_m > 20.0
        assert len(q.rows("measurements", p.uuid)) == 2


def test_cluster_half_to_two_metres_apart_gives_separate_records(tmp_path: Path) -> None:
    cluster = [(0.0, 40.0), (0.0, 40.5), (0.6, 41.5), (-1.0, 43.5)]  # 0.5 m, 1.2 m, 2.0+ m apart
    with Queue(tmp_path / "q.sqlite") as q:
        drive(q, cluster)
        assert q.count() == 4
        # a second pass where one is not seen: the others updated, that one counted as not seen
        drive(q, cluster, skip={1}, t0=3600 * S)
        assert q.count() == 4
        ps = sorted(q.potholes(), key=lambda p: p.lat_deg)
        assert [p.passes_seen for p in ps] == [2, 1, 2, 2]
        assert [p.passes_not_seen for p in ps] == [0, 1, 0, 0]


def test_not_seen_passes_mark_possibly_repaired(tmp_path: Path) -> None:
    with Queue(tmp_path / "q.sqlite") as q:
        drive(q, [(0.0, 40.0)])
        for k in range(3):
            drive(q, [(0.0, 40.0)], skip={0}, t0=(k + 1) * 3600 * S)
        p = next(q.potholes())
        assert p.passes_not_seen == 3 and p.status == "possibly_repaired"


def test_gnss_outage_observations_dead_reckoned_not_dropped(tmp_path: Path) -> None:
    with Queue(tmp_path / "q.sqlite") as q:
        eng, _, _ = drive(q, [(0.3, 40.0)], outage=(0.5, 10.5))  # 10 s without fixes over the pothole
        assert q.count() == 1
        p = next(q.potholes())
        obs = q.rows("observations", p.uuid)
        assert len(obs) >= 30 and all(o["georef"] == "dead_reckoning" for o in obs)
        assert p.position_sigma_m > 0.6  # larger than the 0.5 m of a fix
        assert eng.counters.placed_dead_reckoning == len(obs)
        assert q.rows("provenance", p.uuid)[0]["georef"] == "dead_reckoning"


def _lagging_drive(queue: Queue, cfg: TrackerConfig, lag_s: float) -> TrackerEngine:
    """Drive north past a pothole at n=40 whose observations (fusion, final close) reach the tracker ``lag_s``
    after their stamps: a service lagging its sensors."""
    eng = TrackerEngine(
        cfg,
        queue,
        (1.0, 0.0),
        ProvenanceBase("t", "c", "k", ""),
        source="test",
        publish_alert=lambda _a: None,
        publish_pothole=lambda _p: None,
    )
    dt = 1 / 30
    in_flight: list[tuple[float, object]] = []
    for i in range(int(100 / V / dt)):
        t_s = i * dt
        t = int(t_s * S)
        north = V * t_s
        eng.on_fix(fix(t, north, V, i))
        eng.on_speed(speed(t, V, 0.0, i))
        if 1.0 <= 40.0 - north <= 20.0:
            status = "final" if 40.0 - north < 5 else "provisional"
            in_flight.append((t_s + lag_s, observation(t, north, (0.3, 40.0), track_id=1, seq=i, status=status)))
        while in_flight and in_flight[0][0] <= t_s:
            eng.on_observation(in_flight.pop(0)[1])  # type: ignore[arg-type]
        eng.tick()
    eng.flush()
    return eng


def test_late_observations_join_their_track_not_a_second_record(tmp_path: Path) -> None:
    with Queue(tmp_path / "q.sqlite") as q:
        _lagging_drive(q, TrackerConfig(), lag_s=1.5)
        assert q.count() == 1
        p = next(q.potholes())
        assert p.observations == len(q.rows("observations", p.uuid)) >= 40
    # closed as soon as passed, the same lag splits the pothole into two records
    with Queue(tmp_path / "q0.sqlite") as q0:
        _lagging_drive(q0, TrackerConfig(late_observation_s=0.0), lag_s=1.5)
        assert q0.count() >= 2
