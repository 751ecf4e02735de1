"""Benchmarks of the fusion pipeline (discovered by ``pothole bench``), on real simulated VLP-32C sweeps at 40 mph
(a 120 m drive with potholes, pre-rendered in memory so only the pipeline is timed), one core.

* ``fusion.sweep_vlp32c``: the per-sweep path alone (decode, deskew, ground registration, into the map: what the
  service does for every sweep, in order; detection runs apart). Baseline: the bare numpy bincount of each
  sweep's points into 5 cm cells (what accumulation alone costs); the 100 ms sweep period is a figure beside it.
  Targets on the development machine: median <= 5 ms, p99 <= 20 ms.
* ``fusion.detect_per_metre``: detection's cost per metre of road, both bands, as the service runs it when it
  keeps up (a job per band every 2 m, each on a window 3.6 times the new road): the samples are each job's time
  over the road it examined. Baseline: the per-sweep path's cost per metre of the same drive (so the ratio says
  what detection costs next to accumulation). Figures: the total per metre keeping up and caught up (the
  detection thread behind by 4 s: batches over whole stretches, stale provisional jobs shed), and the share of
  one core each needs at 50 mph.
"""

from __future__ import annotations

import contextlib
import functools
import os
import time

import numpy as np

from edge.config import load_config, shipped_config_path
from services.fusion_pipeline.backlog import Backlog
from services.fusion_pipeline.pipeline import BandJob, FusionPipeline
from tools.bench.registry import BenchReport, stats
from tools.bench.registry import register as register_bench
from tools.fusion_sim import SimDrive, SimStep
from tools.sim.scenario import random_scenario

MPS_50MPH = 50 * 0.44704


def _one_core() -> None:
    if hasattr(os, "sched_setaffinity"):
        with contextlib.suppress(OSError):
            os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})


@functools.cache
def _drive() -> tuple[SimDrive, tuple[SimStep, ...]]:
    cfg = load_config(shipped_config_path())
    drive = SimDrive(random_scenario(6, 11, 40.0, length_m=120.0), cfg)
    return drive, tuple(drive.steps())


def _bincount(xyz: np.ndarray) -> None:
    ix = np.floor(xyz[:, 0] / 0.05).astype(np.int64)
    iy = np.floor(xyz[:, 1] / 0.05).astype(np.int64)
    key = (ix - ix.min()) * (int(iy.max() - iy.min()) + 1) + (iy - iy.min())
    np.bincount(key, weights=xyz[:, 2])


@register_bench("fusion.sweep_vlp32c")
def bench_sweep() -> BenchReport:
    _one_core()
    drive, steps = _drive()
    pipe = FusionPipeline.from_config(drive.cfg)
    samples: list[float] = []
    base: list[float] = []
    jobs = 0
    n_points = []
    for st in steps:
        for s in st.speeds:
            pipe.on_speed(s)
        xyz = st.scan.xyz.to_numpy()
        n_points.append(xyz.shape[0])
        t0 = time.perf_counter()
        acc = pipe.accumulate(st.scan)
        samples.append(time.perf_counter() - t0)
        jobs += len(acc.jobs) if acc is not None else 0
        t0 = time.perf_counter()
        _bincount(xyz)
        base.append(time.perf_counter() - t0)
    m = stats(samples)
    return BenchReport(
        name="fusion.sweep_vlp32c",
        what="fusion's per-sweep path (decode, deskew, ground, into the map) on simulated VLP-32C sweeps, 40 mph",
        measured=m,
        baseline_name="np.bincount of the same sweep into 5 cm cells",
        baseline=stats(base),
        figures={
            "sweeps": len(samples),
            "points_per_sweep": int(np.median(n_points)),
            "detection_jobs_scheduled": jobs,
            "sweep_period_ms": 100.0,
            "median_ms": round(m.median * 1e3, 2),
            "p95_ms": round(m.p95 * 1e3, 2),
            "p99_ms": round(float(np.percentile(samples, 99)) * 1e3, 2),
            "target_median_ms": 5.0,
            "target_p99_ms": 20.0,
        },
    )


def _run_jobs(pipe: FusionPipeline, jobs: list[BandJob], per_metre: list[float] | None = None) -> float:
    """Run jobs (window, detection, observations); their total time, each job's time per metre of its road."""
    total = 0.0
    for job in jobs:
        t0 = time.perf_counter()
        pipe.emit(job, *pipe.detect(pipe.window_for(job)))
        dt = time.perf_counter() - t0
        total += dt
        if per_metre is not None:
            per_metre.append(dt / job.travelled_m)
    return total


@register_bench("fusion.detect_per_metre")
def bench_detect() -> BenchReport:
    _one_core()
    drive, steps = _drive()
    cfg = drive.cfg
    # keeping up: every sweep's jobs at once; the per-sweep path timed beside it
    pipe = FusionPipeline.from_config(cfg)
    per_metre: list[float] = []
    sweep_per_metre: list[float] = []
    detect_s = sweep_s = sweep_m = 0.0
    d_prev: float | None = None
    d0: float | None = None
    d1 = 0.0
    for st in steps:
        for s in st.speeds:
            pipe.on_speed(s)
        t0 = time.perf_counter()
        acc = pipe.accumulate(st.scan)
        dt = time.perf_counter() - t0
        if acc is None:
            continue
        if d_prev is not None and acc.distance_m > d_prev:
            sweep_per_metre.append(dt / (acc.distance_m - d_prev))
            sweep_s += dt
            sweep_m += acc.distance_m - d_prev
        d_prev = acc.distance_m
        if acc.jobs:
            d0 = acc.distance_m if d0 is None else d0
            d1 = acc.distance_m
            detect_s += _run_jobs(pipe, acc.jobs, per_metre)
    road_m = max(d1 - (d0 or 0.0), 1e-9)  # the road detection ran over (after the warm-up)
    # caught up: the detection thread 40 sweeps (4 s) behind, batch by batch
    late = FusionPipeline.from_config(cfg)
    c = late.cfg
    backlog = Backlog(stale_m=c.provisional_x_m - c.final_x_m)
    late_s = 0.0
    for i, st in enumerate(steps):
        for s in st.speeds:
            late.on_speed(s)
        acc = late.accumulate(st.scan, 0, backlog.hold())
        if acc is not None:
            backlog.push(acc)
        while i % 40 == 39 or i == len(steps) - 1:
            batch = backlog.take()
            if batch is None:
                break
            late_s += _run_jobs(late, batch.jobs)
            backlog.done()
    keep_up_ms_m = detect_s / road_m * 1e3
    late_ms_m = late_s / road_m * 1e3
    budget_ms_m = 1e3 / MPS_50MPH
    return BenchReport(
        name="fusion.detect_per_metre",
        what="fusion detection (window, background, region growing, measurement, emit) per metre of road, 40 mph",
        measured=stats(per_metre),
        baseline_name="the per-sweep path per metre of the same drive",
        baseline=stats(sweep_per_metre),
        figures={
            "jobs": len(per_metre),
            "road_m": round(road_m, 1),
            "keeping_up_ms_per_m": round(keep_up_ms_m, 2),
            "caught_up_ms_per_m": round(late_ms_m, 2),
            "sweep_path_ms_per_m": round(sweep_s / max(sweep_m, 1e-9) * 1e3, 2),
            "budget_ms_per_m_at_50mph": round(budget_ms_m, 2),
            "core_share_at_50mph_keeping_up": round(keep_up_ms_m / budget_ms_m, 3),
            "core_share_at_50mph_caught_up": round(late_ms_m / budget_ms_m, 3),
            "merged_jobs": backlog.counters.merged,
            "provisional_shed": backlog.counters.shed,
        },
    )
