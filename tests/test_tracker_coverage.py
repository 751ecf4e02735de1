"""The tracker decides a pass (closes a track, marks a known pothole "not seen") only behind every running
pipeline's coverage watermark (services/tracking/coverage.py through the engine, data time, a real Queue): a
pipeline 5 s behind its sensors gives one record per pothole and no false "possibly repaired"; without
watermarks the same drive splits records and repairs potholes that are there; a pipeline whose watermark stops
is waited for only coverage_timeout_s; at stop everything is decided."""

from __future__ import annotations

import time
import tomllib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import msgspec
import pytest
from harness import make_config, start, tool_bus, wait_for
from tracker_sim import fix, observation, speed

from edge import keys
from edge.config import ConfigError, from_dict, load_config, shipped_config_path
from edge.config.schema import TrackerConfig
from edge.health import HealthTracker
from edge.messages import Coverage, GnssFix, Observation, VehicleSpeed
from edge.queue import Queue
from services.tracking.coverage import CoverageWatermarks
from services.tracking.engine import ProvenanceBase, TrackerEngine

S = 1_000_000_000
V = 13.4  # 30 mph
DT_S = 0.1  # fixes, speed and the pipelines' work at 10 Hz
HOLES = [(0.3, 30.0), (-0.4, 60.0), (0.2, 95.0)]  # ENU of the potholes on the road north


@dataclass
class Pipeline:
    """A pipeline ``lag_s`` behind its sensors: at drive time t it publishes what it saw at t - lag_s (each pothole
    4-20 m ahead: provisional, final within 5.5 m), then, when ``watermarks``, its coverage watermark
    t - ``watermark_lag_s`` (by default lag_s: every pothole passed by then has had its observations published).
    From ``stops_at_s`` it publishes nothing (hung), from ``resumes_at_s`` again."""

    name: str
    lag_s: float = 0.0
    watermarks: bool = True
    watermark_lag_s: float | None = None
    stops_at_s: float | None = None
    resumes_at_s: float | None = None
    sent: list[int] = field(default_factory=list)  # the watermarks it published
    # its observations reach the tracker this long after the watermarks published with them (Zenoh keeps the order
    # of one key, not of two); ``names_seq``: its watermarks name the newest observation published before them
    overtaken_s: float = 0.0
    names_seq: bool = True
    in_flight: list[tuple[float, Observation]] = field(default_factory=list)
    last_seq: int = -1

    def publishes(self, t_s: float) -> bool:
        if self.stops_at_s is None or t_s < self.stops_at_s:
            return True
        return self.resumes_at_s is not None and t_s >= self.resumes_at_s


def engine(queue: Queue, health: HealthTracker | None = None, **cfg: float) -> TrackerEngine:
    return TrackerEngine(
        TrackerConfig(**cfg),  # type: ignore[arg-type]
        queue,
        (1.0, 0.0),
        ProvenanceBase("t", "c", "k", ""),
        source="test",
        publish_alert=lambda _a: None,
        publish_pothole=lambda _p: None,
        health=health,
    )


def drive(
    eng: TrackerEngine,
    pipelines: list[Pipeline],
    *,
    holes: list[tuple[float, float]] = HOLES,
    duration_s: float = 20.0,
    start_s: float = 0.0,
    at: Callable[[float], None] | None = None,
    flush: bool = True,
    ticks: bool = True,
) -> TrackerEngine:
    """North from n=0 at V for ``duration_s`` of data time starting at ``start_s``; fixes and speed on time,
    each pipeline's observations and watermarks as it publishes them; a tick each step, ``at(t_s)`` after it."""
    for i in range(round(duration_s / DT_S) + 1):
        t_s = i * DT_S
        t = int((start_s + t_s) * S)
        eng.on_fix(fix(t, V * t_s, V, i))
        eng.on_speed(speed(t, V, 0.0, i))
        for p in pipelines:
            if not p.publishes(t_s):
                continue
            j = i - round(p.lag_s / DT_S)  # the step whose data the pipeline finished now
            seen_north = V * j * DT_S
            for k, (e, n) in enumerate(holes):
                if j >= 0 and 4.0 <= n - seen_north <= 20.0:
                    status = "final" if n - seen_north < 5.5 else "provisional"
                    p.last_seq += 1
                    o = observation(
                        int((start_s + j * DT_S) * S), seen_north, (e, n), track_id=k + 1, pipeline=p.name, seq=j
                    )
                    o = msgspec.structs.replace(o, status=status, seq=p.last_seq)
                    p.in_flight.append((t_s + p.overtaken_s, o))
            while p.in_flight and p.in_flight[0][0] <= t_s + 1e-9:
                eng.on_observation(p.in_flight.pop(0)[1])
            if p.watermarks:
                lag = p.lag_s if p.watermark_lag_s is None else p.watermark_lag_s
                w = int((start_s + t_s - lag) * S)
                eng.on_coverage(_coverage(p.name, w, i, p.last_seq if p.names_seq else -1))
                p.sent.append(w)
        if ticks:
            eng.tick()
        if at is not None:
            at(t_s)
    if flush:
        eng.flush()
    return eng


def _coverage(pipeline: str, stamp_ns: int, seq: int, last_observation_seq: int = -1) -> Coverage:
    return Coverage(
        stamp_ns=stamp_ns,
        recv_mono_ns=0,
        seq=seq,
        source=f"service-{pipeline}",
        pipeline=pipeline,  # type: ignore[arg-type]
        last_observation_seq=last_observation_seq,
    )


@pytest.mark.parametrize("names_seq", [True, False])
def test_a_watermark_that_overtakes_its_observations_is_held_until_they_come(tmp_path: Path, names_seq: bool) -> None:
    """Observations that reach the tracker 2 s after the watermarks published after them (no hold besides the
    watermark: late_observation_s 0): the watermark names the newest observation it covers and waits for it, one
    track per pothole; a watermark that names none is applied on arrival and closes tracks before their final
    observations came (their previews dropped, a second track opened: the test can fail)."""
    with Queue(str(tmp_path / "q.sqlite"), targets=[]) as q:
        pipe = Pipeline("fusion", lag_s=1.0, overtaken_s=2.0, names_seq=names_seq)
        eng = drive(engine(q, late_observation_s=0.0), [pipe], duration_s=14.0)
        split = eng.counters.extra.get("unconfirmed_previews", 0)  # tracks closed before their final came
        assert q.count() == 3
        if names_seq:
            assert split == 0 and eng.counters.stored == 3
        else:
            assert split > 0


@pytest.mark.parametrize("watermarks", [True, False])
def test_a_pipeline_5_s_behind_its_sensors_gives_one_record_per_pothole_with_watermarks(
    tmp_path: Path, watermarks: bool
) -> None:
    """A first drive on time stores two of the potholes; three more drives with the fusion pipeline 5 s behind
    its sensors (the third pothole new on the first of them). With watermarks every pass updates its record and
    none is judged not seen; without them (the 3 s hold alone) a known pothole is decided "not seen" before its
    late observations came, which then open a second record, and three such passes mark it possibly repaired."""
    with Queue(str(tmp_path / "q.sqlite"), targets=[]) as q:
        first = drive(engine(q), [Pipeline("fusion")], holes=HOLES[:2])
        assert first.counters.stored == 2 and q.count() == 2
        originals = {h.uuid for h in q.potholes()}
        late = []
        for d in range(3):
            pipe = Pipeline("fusion", lag_s=5.0, watermarks=watermarks)
            late.append(drive(engine(q), [pipe], start_s=100.0 * (d + 1)))
        holes = list(q.potholes())
        if not watermarks:  # the same drive proves that the test can fail
            assert late[0].counters.not_seen == 2 and len(holes) > 3
            assert {h.uuid for h in holes if h.status == "possibly_repaired"} == originals
            return
        assert [e.counters.not_seen for e in late] == [0, 0, 0]
        assert [(e.counters.stored, e.counters.updated) for e in late] == [(1, 2), (0, 3), (0, 3)]
        assert len(holes) == 3 and {h.status for h in holes} == {"active"}
        assert sorted((h.passes_seen, h.passes_not_seen) for h in holes) == [(3, 0), (4, 0), (4, 0)]
        assert all(e.counters.extra.get("coverage_timeouts", 0) == 0 for e in late)


def test_a_track_is_held_until_the_watermark_passes_it_and_no_longer(tmp_path: Path) -> None:
    """One pothole, fusion 8 s behind with watermarks: the observations reach the tracker from 8.8 s (the pothole
    20 m ahead at 0.8 s), the vehicle long past it, so the track is passed as it opens. The pass is dated when the
    vehicle went 1 m past the pothole (2.3 s of data time), and the track is written once the watermark (t - 8 s)
    reaches that moment, at 10.4 s: not when the tick noticed it plus the lag (16.8 s), and not at once."""
    steps: list[tuple[float, int, int]] = []
    with Queue(str(tmp_path / "q.sqlite"), targets=[]) as q:
        eng = engine(q)
        drive(
            eng,
            [Pipeline("fusion", lag_s=8.0)],
            holes=HOLES[:1],
            at=lambda t_s: steps.append((t_s, len(eng.assoc.tracks), q.count())),
            flush=False,
        )
        opened_s = next(t for t, tracks, _ in steps if tracks)
        written_s = next(t for t, _, n in steps if n)
        assert abs(opened_s - 8.8) < 0.05 and abs(written_s - 10.4) < 0.05, (opened_s, written_s)
        eng.flush()
        assert q.count() == 1 and eng.counters.stored == 1


def test_a_stopped_watermark_is_waited_for_only_the_timeout_and_health_says_so(tmp_path: Path) -> None:
    """Fusion and mono 0.5 s behind; mono hangs at 2 s (nothing more from it) and resumes at 20 s. The record
    (passed at 2.4 s, mono's last watermark 1.4 s) waits for mono until its watermark is coverage_timeout_s (10 s)
    behind, then is written without it; health says degraded naming mono and how far behind it is, and is ok
    again once mono's watermark catches up."""
    health = HealthTracker()
    states: dict[float, tuple[str, str, int]] = {}
    with Queue(str(tmp_path / "q.sqlite"), targets=[]) as q:
        eng = engine(q, health, coverage_timeout_s=10.0)
        mono = Pipeline("mono", lag_s=0.5, stops_at_s=2.0, resumes_at_s=20.0)
        drive(
            eng,
            [Pipeline("fusion", lag_s=0.5), mono],
            holes=HOLES[:1],
            duration_s=24.0,
            at=lambda t_s: states.__setitem__(round(t_s, 1), (health.state, health.status, q.count())),
            flush=False,
        )
        assert states[5.0][2] == 0 and states[11.4][2] == 0 and states[11.4][0] != "degraded"  # held for mono
        state, status, count = states[11.5]
        assert count == 1 and state == "degraded" and status == "coverage of mono 10.1 s behind: no longer waited for"
        assert states[19.9][:2] == ("degraded", "coverage of mono 18.5 s behind: no longer waited for")
        assert health.errors.get("coverage_timeout") == 1 and eng.counters.extra["coverage_timeouts"] == 1
        assert states[20.0][:2] == ("ok", "tracking")  # mono caught up: waited for again
        assert eng.coverage.timeouts == 1 and max(mono.sent) == int(23.5 * S)
        eng.flush()
        assert q.count() == 1


def test_at_stop_every_held_track_and_known_pass_is_decided(tmp_path: Path) -> None:
    """Fusion's observations on time, its watermark 12 s behind (within the timeout): at the end of the drive a
    new pothole's track and the pass of a stored pothole that is not there any more are still waiting; the stop
    writes the record and the not-seen pass."""
    with Queue(str(tmp_path / "q.sqlite"), targets=[]) as q:
        drive(engine(q), [Pipeline("fusion")], holes=HOLES[1:2])  # stored, then repaired
        eng = engine(q)
        drive(
            eng,
            [Pipeline("fusion", watermark_lag_s=12.0)],
            holes=HOLES[:1],
            duration_s=10.0,
            start_s=100.0,
            flush=False,
        )
        assert q.count() == 1 and (eng.counters.stored, eng.counters.not_seen) == (0, 0)
        assert len(eng.assoc.tracks) == 1
        eng.flush()
        assert (eng.counters.stored, eng.counters.not_seen) == (1, 1) and q.count() == 2


def test_watermarks_never_go_back_and_only_running_pipelines_count() -> None:
    w = CoverageWatermarks(30.0)
    assert w.covers(10 * S, 10 * S)  # no pipeline running: nothing to wait for
    w.update("fusion", 5 * S)
    w.update("fusion", 3 * S)  # a late duplicate cannot undo what was covered
    assert w.marks == {"fusion": 5 * S}
    assert w.covers(5 * S, 6 * S) and not w.covers(5 * S + 1, 6 * S)
    w.update("mono", 9 * S)
    assert not w.covers(6 * S, 10 * S)  # fusion has not covered it
    assert w.covers(6 * S, 36 * S) and w.transitions(36 * S)[0].pipeline == "fusion"  # fusion 31 s behind
    assert w.stale == {"fusion"} and w.timeouts == 1 and w.stale_report(36 * S).startswith("coverage of fusion 31.0")
    with pytest.raises(ValueError, match="coverage timeout"):
        CoverageWatermarks(0.0)


def test_the_config_check_names_a_coverage_timeout_below_the_hold() -> None:
    tree = tomllib.loads(shipped_config_path().read_text())
    tree["tracker"] = {"late_observation_s": 3.0, "coverage_timeout_s": 2.0}
    with pytest.raises(ConfigError) as err:
        from_dict(tree, "test.toml")
    found = [str(p) for p in err.value.problems]
    assert any(p.startswith("tracker.coverage_timeout_s: 2.0 must be above tracker.late_observation_s") for p in found)
    assert from_dict({**tree, "tracker": {}}, "test.toml").tracker.coverage_timeout_s == 30.0


def test_the_tracker_process_waits_for_the_watermark_it_receives_over_zenoh(tmp_path: Path) -> None:
    """The real tracker process, a pothole stored on an earlier drive, the fusion pipeline 8 s behind its sensors
    publishing its observations and then its watermark (a real Zenoh session, the pipeline's key and QoS): the
    pass updates the stored record and is not judged "not seen" (without the watermarks the 3 s hold decides it
    ~3 s before its observations arrive)."""
    cfgpath = make_config(tmp_path)
    cfg = load_config(cfgpath)
    v = cfg.vehicle.id
    with Queue(cfg.queue.path, targets=[t.url for t in cfg.sync.targets]) as q:
        drive(engine(q), [Pipeline("fusion")], holes=HOLES[:1])  # the earlier drive
        (stored,) = [h.uuid for h in q.potholes()]
    proc = start(tmp_path, "tracker", "service", "tracker", "--config", str(cfgpath))
    try:
        with tool_bus(cfgpath) as bus:
            assert wait_for(lambda: bool(bus.alive(keys.liveliness(v, "service-tracker"), 0.3)), 20), proc.log()
            fix_pub = bus.publisher(keys.gnss_fix(v, "main"), GnssFix)
            spd_pub = bus.publisher(keys.vehicle_speed(v, "vehicle"), VehicleSpeed)
            obs_pub = bus.publisher(keys.observation(v, "fusion"), Observation)
            cov_pub = bus.publisher(keys.coverage(v, "fusion"), Coverage)
            time.sleep(0.5)
            t0 = time.time_ns() - 60 * S
            lag = 80  # steps of DT_S: 8 s
            e, n = HOLES[0]
            for i in range(221):
                t = t0 + int(i * DT_S * S)
                fix_pub.put(fix(t, V * i * DT_S, V, i))
                spd_pub.put(speed(t, V, 0.0, i))
                j = i - lag
                seen_north = V * j * DT_S
                if j >= 0 and 4.0 <= n - seen_north <= 20.0:
                    status = "final" if n - seen_north < 5.5 else "provisional"
                    o = observation(t0 + int(j * DT_S * S), seen_north, (e, n), seq=j)
                    obs_pub.put(msgspec.structs.replace(o, status=status))
                cov_pub.put(_coverage("fusion", t0 + int(j * DT_S * S), i))
                time.sleep(0.02)
            time.sleep(0.5)
    finally:
        rc = proc.stop()
    log = proc.log()
    assert rc == 0, log
    assert "not seen uuid=" not in log and f"updated uuid={stored}" in log, log
    assert "coverage=fusion:" in log and "coverage_timeouts=0" in log, log
    with Queue(cfg.queue.path, readonly=True) as q:
        (p,) = list(q.potholes())
        assert (p.uuid, p.passes_seen, p.passes_not_seen, p.status) == (stored, 2, 0, "active")


def test_a_tracker_that_ticks_only_after_the_whole_drive_dates_each_pass_when_it_happened(tmp_path: Path) -> None:
    """A tracker busy catching up takes the whole drive in before its first tick (data time stands still after
    it): each pass is dated when the vehicle went past, not when the tick noticed, so the tracks passed long enough
    ago close at that tick instead of waiting for data time that never comes."""
    with Queue(str(tmp_path / "q.sqlite"), targets=[]) as q:
        eng = drive(engine(q), [Pipeline("fusion")], duration_s=12.0, ticks=False, flush=False)
        eng.tick()
        # at 12 s the vehicle is 160 m up the road: the potholes at 30, 60 and 95 m were passed 3.5 s ago or more
        assert eng.counters.stored == 3 and q.count() == 3
