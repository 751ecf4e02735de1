"""Detection behind the sweeps (in process, the pure pipeline and its backlog, no thread): a detection worker that
runs its jobs late, in batches, still examines every stretch of road; the map holds the road of the jobs still to
run; the hard cap drops and counts; the coverage watermark never runs ahead of a final observation."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import pytest

from edge.config import load_config, shipped_config_path
from edge.messages import Observation
from services.fusion_pipeline.backlog import Backlog
from services.fusion_pipeline.pipeline import FusionPipeline, Mark
from tools.fusion_sim import SimDrive, SimStep
from tools.sim import matcher, truth
from tools.sim.placed import placed_by_truth
from tools.sim.scenario import random_scenario


@pytest.fixture(scope="module")
def drive() -> tuple[SimDrive, list[SimStep]]:
    """120 m at 30 mph, 4 potholes (the last ~80 m along): long enough for a backlog past the map's reach."""
    cfg = load_config(shipped_config_path())
    d = SimDrive(random_scenario(4, 7, 30.0, length_m=120.0), cfg)
    return d, list(d.steps())


@dataclass
class Late:
    pipe: FusionPipeline
    backlog: Backlog
    finals: list[Observation] = field(default_factory=list)
    # every final observation as it came out: (its pothole's odometry travel along the road, the last watermark
    # published before it)
    final_after: list[tuple[float, Mark | None]] = field(default_factory=list)
    marks: list[Mark] = field(default_factory=list)
    max_tiles: int = 0


def _late(d: SimDrive, steps: list[SimStep], every: int, *, limit_m: float = 200.0, hold: bool = True) -> Late:
    """The sweeps in order; the detection jobs run only every ``every`` sweeps (all that are pending, batch by
    batch, as the service's detection thread does when it is behind), and at the end."""
    pipe = FusionPipeline.from_config(d.cfg)
    c = pipe.cfg
    run = Late(pipe, Backlog(limit_m=limit_m, stale_m=c.provisional_x_m - c.final_x_m))

    def work() -> None:
        while (batch := run.backlog.take()) is not None:
            for job in batch.jobs:
                for o in pipe.emit(job, *pipe.detect(pipe.window_for(job))):
                    if o.status == "final":
                        run.finals.append(o)
                        along = job.distance_m + o.position_m[0]  # the pothole's travel: job + ahead of it
                        run.final_after.append((along, run.marks[-1] if run.marks else None))
                run.backlog.job_done()
            if batch.mark is not None:
                run.marks.append(batch.mark)
            run.backlog.done()

    for i, st in enumerate(steps):
        for s in st.speeds:
            pipe.on_speed(s)
        for f in st.fixes:
            pipe.on_fix(f)
        acc = pipe.accumulate(st.scan, 0, run.backlog.hold() if hold else None)
        if acc is not None:
            run.backlog.push(acc)
        run.max_tiles = max(run.max_tiles, len(pipe.map.tiles))
        if i % every == every - 1:
            work()
    work()
    return run


def _matched(d: SimDrive, finals: list[Observation]) -> set[Any]:
    found = placed_by_truth(d.scenario, finals, "fusion", d.start_ns / 1e9, d.pose)
    return {p.truth_id for p in matcher.match(truth.build(d.surface), found).pairs}


def _in_order(d: SimDrive, steps: list[SimStep]) -> list[Observation]:
    pipe = FusionPipeline.from_config(d.cfg)
    out: list[Observation] = []
    for st in steps:
        for s in st.speeds:
            pipe.on_speed(s)
        for f in st.fixes:
            pipe.on_fix(f)
        out += [o for o in pipe.on_scan(st.scan) if o.status == "final"]
    return out


def test_detection_running_late_in_batches_finds_what_in_order_finds(drive: tuple[SimDrive, list[SimStep]]) -> None:
    """Jobs run 7 s (70 sweeps, ~90 m) behind: merged per stretch, stale provisional jobs shed, the map holding
    the road of the oldest job: the same potholes as detection at every sweep. Without the hold, the tiles of
    the oldest jobs are evicted before they run and potholes are lost."""
    d, steps = drive
    expected = _matched(d, _in_order(d, steps))
    assert len(expected) >= 3
    late = _late(d, steps, 70)
    assert _matched(d, late.finals) == expected
    b = late.backlog.counters
    assert b.merged > 0 and b.shed > 0 and b.overrun == 0
    keeping_up = _late(d, steps, 1)
    assert keeping_up.backlog.counters.shed == 0 and keeping_up.backlog.counters.merged == 0
    assert late.max_tiles > keeping_up.max_tiles  # the map held the road behind
    unheld = _late(d, steps, 70, hold=False)
    assert len(_matched(d, unheld.finals)) < len(expected)


def test_the_hard_cap_drops_the_oldest_jobs_and_counts_them(drive: tuple[SimDrive, list[SimStep]]) -> None:
    d, steps = drive
    capped = _late(d, steps, 70, limit_m=20.0)
    b = capped.backlog.counters
    assert b.overrun > 0 and b.overrun_m > 20.0
    assert capped.max_tiles < _late(d, steps, 70).max_tiles  # memory bounded by the cap
    assert len(_matched(d, capped.finals)) < len(_matched(d, _in_order(d, steps)))


@pytest.mark.parametrize("every", [1, 30])
def test_the_watermark_never_runs_ahead_of_a_final_observation(
    drive: tuple[SimDrive, list[SimStep]], every: int
) -> None:
    """Once a watermark at travel D is out, no final observation of a pothole the vehicle had passed by then
    (along the road before D) comes after it; the watermarks only advance."""
    d, steps = drive
    late = _late(d, steps, every)
    assert late.finals and len(late.marks) >= 5
    for a, b in zip(late.marks, late.marks[1:], strict=False):
        assert b.stamp_ns > a.stamp_ns and b.distance_m >= a.distance_m
    for along, mark in late.final_after:
        assert mark is None or along > mark.distance_m - 0.1, (along, mark)
    assert late.marks[-1].distance_m > late.final_after[-1][0] - 2.0  # and it caught up at the end


def test_a_batch_merges_the_stretch_and_keeps_the_bands_apart(drive: tuple[SimDrive, list[SimStep]]) -> None:
    """A batch taken behind covers several sweeps' jobs as one per band (provisional first), over the sum of
    their stretches, at most catch_up_m of final band; the mark it carries is its newest sweep's."""
    d, steps = drive
    pipe = FusionPipeline.from_config(d.cfg)
    bl = Backlog(catch_up_m=8.0, stale_m=1e9)
    for st in steps[:60]:
        for s in st.speeds:
            pipe.on_speed(s)
        acc = pipe.accumulate(st.scan, 0, bl.hold())
        if acc is not None:
            bl.push(acc)
    scheduled = bl.pending()
    batch = bl.take()
    assert batch is not None and batch.sweeps > 1
    bands = [j.band for j in batch.jobs]
    assert bands == ["provisional", "final"]
    final = batch.jobs[1]
    assert 4.0 <= final.travelled_m <= 8.0
    assert batch.mark is not None and batch.mark.stamp_ns <= final.t_ref_ns
    assert bl.hold() is not None and bl.pending() == scheduled - bl.counters.merged
    bl.job_done()
    bl.job_done()
    bl.done()
    assert bl.pending() == scheduled - bl.counters.merged - 2
