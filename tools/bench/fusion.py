"""Benchmark of the fusion pipeline (discovered by ``pothole bench``).

* ``fusion.sweep_vlp32c``: per-sweep processing time of the whole pipeline (deskew, ground fit, map
  accumulation, band detection, observations) on real simulated VLP-32C sweeps at 40 mph (a 60 m drive with
  potholes, pre-rendered in memory so only the pipeline is timed), one core. Baseline: the bare numpy
  bincount of each sweep's points into 5 cm cells (what accumulation alone costs); the 100 ms sweep period is
  a figure beside it. Goal: <= 20 ms median.
"""

from __future__ import annotations

import contextlib
import os
import time

import numpy as np

from edge.config import load_config, shipped_config_path
from services.fusion_pipeline.pipeline import FusionPipeline
from tools.bench.registry import BenchReport, stats
from tools.bench.registry import register as register_bench
from tools.fusion_sim import SimDrive
from tools.sim.scenario import random_scenario


def _bincount(xyz: np.ndarray) -> None:
    ix = np.floor(xyz[:, 0] / 0.05).astype(np.int64)
    iy = np.floor(xyz[:, 1] / 0.05).astype(np.int64)
    key = (ix - ix.min()) * (int(iy.max() - iy.min()) + 1) + (iy - iy.min())
    np.bincount(key, weights=xyz[:, 2])


@register_bench("fusion.sweep_vlp32c")
def bench_sweep() -> BenchReport:
    if hasattr(os, "sched_setaffinity"):
        with contextlib.suppress(OSError):
            os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    cfg = load_config(shipped_config_path())
    drive = SimDrive(random_scenario(4, 11, 40.0, length_m=60.0), cfg)
    steps = list(drive.steps())
    pipe = FusionPipeline.from_config(cfg)
    samples: list[float] = []
    base: list[float] = []
    obs = 0
    n_points = []
    for st in steps:
        for s in st.speeds:
            pipe.on_speed(s)
        xyz = st.scan.xyz.to_numpy()
        n_points.append(xyz.shape[0])
        t0 = time.perf_counter()
        obs += len(pipe.on_scan(st.scan))
        samples.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        _bincount(xyz)
        base.append(time.perf_counter() - t0)
    return BenchReport(
        name="fusion.sweep_vlp32c",
        what="per-sweep fusion pipeline (deskew, ground, map, band detection) on simulated VLP-32C sweeps, 40 mph",
        measured=stats(samples),
        baseline_name="np.bincount of the same sweep into 5 cm cells",
        baseline=stats(base),
        figures={
            "sweeps": len(samples),
            "points_per_sweep": int(np.median(n_points)),
            "observations": obs,
            "sweep_period_ms": 100.0,
            "median_ms": round(float(np.median(samples)) * 1e3, 2),
            "p95_ms": round(float(np.percentile(samples, 95)) * 1e3, 2),
        },
    )
