"""Benchmarks of the geometry chain (discovered by ``pothole bench``).

* ``geometry.profile_cloud_60k``: a 60k-point road patch (2 x 1.5 m, two potholes, 2 mm noise, 0.5 %
  outliers, tilted) through the whole 3D-profile chain: PCA, grid, RANSAC, regions, measurements.
* ``geometry.profile_grid_512``: a 512 x 384 height grid through :func:`measure_grid`.
* ``geometry.fusion_box_2k``: Talha et al. on the 2,000 points of one detector box.
The goal is <= 20 ms on one core for the 60k cloud (the fusion target; the sweep period is 100 ms).
"""

from __future__ import annotations

import numpy as np

from edge.geometry.fusion_measure import measure_box_points
from edge.geometry.profile import measure_cloud, measure_grid
from tools.bench.registry import BenchReport, constant, measure, register


def _bowl(x: np.ndarray, y: np.ndarray, cx: float, cy: float, r: float, h: float) -> np.ndarray:
    return np.clip(h * (1.0 - ((x - cx) ** 2 + (y - cy) ** 2) / (r * r)), 0.0, None)


def road_patch(n: int = 60_000, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A tilted road patch with two bowls; returns (points, up)."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(-1.0, 1.0, n)
    y = rng.uniform(-0.75, 0.75, n)
    z = -_bowl(x, y, -0.4, 0.1, 0.25, 0.05) - _bowl(x, y, 0.5, -0.2, 0.18, 0.035) + rng.normal(0, 0.002, n)
    k = n // 200
    z[rng.choice(n, k, replace=False)] += rng.choice([-1.0, 1.0], k) * rng.uniform(0.05, 0.3, k)
    t = np.radians(4.0)
    rot = np.array([[1.0, 0, 0], [0, np.cos(t), -np.sin(t)], [0, np.sin(t), np.cos(t)]])
    return np.column_stack([x, y, z]) @ rot.T + np.array([3.0, 0.5, -1.8]), rot[:, 2]


@register("geometry.profile_cloud_60k")
def bench_profile_cloud() -> BenchReport:
    pts, up = road_patch()
    res = measure_cloud(pts, up=up)
    a = np.column_stack([pts[:, 0], pts[:, 1], np.ones(len(pts))])
    return BenchReport(
        name="geometry.profile_cloud_60k",
        what="60k-point cloud through the whole 3D-profile chain (PCA, grid, RANSAC, regions, measures)",
        measured=measure(lambda: measure_cloud(pts, up=up), repeat=20),
        baseline_name="np.linalg.lstsq plane fit of the same 60k points",
        baseline=measure(lambda: np.linalg.lstsq(a, pts[:, 2], rcond=None), repeat=20),
        figures={
            "grid": list(res.depth.shape),
            "step_mm": round(res.step_m * 1000, 2),
            "potholes": len(res.potholes),
            "goal_s": 0.020,
        },
    )


@register("geometry.profile_grid_512")
def bench_profile_grid() -> BenchReport:
    m, n, step = 512, 384, 0.005
    rng = np.random.default_rng(1)
    x = (np.arange(m) + 0.5)[:, None] * step
    y = (np.arange(n) + 0.5)[None, :] * step
    h = 0.01 * x + 0.005 * y - _bowl(x, y, 1.0, 0.9, 0.3, 0.05) - _bowl(x, y, 2.0, 1.2, 0.2, 0.03)
    h = h + rng.normal(0, 0.001, h.shape)
    obs = rng.random(h.shape) > 0.05
    count = np.where(obs, 3, 0)
    res = measure_grid(h, obs, step_m=step, count=count)
    return BenchReport(
        name="geometry.profile_grid_512",
        what="512 x 384 height grid through measure_grid (RANSAC, regions, measures)",
        measured=measure(lambda: measure_grid(h, obs, step_m=step, count=count), repeat=20),
        baseline_name="sweep period 100 ms",
        baseline=constant(0.100),
        figures={"potholes": len(res.potholes)},
    )


@register("geometry.fusion_box_2k")
def bench_fusion_box() -> BenchReport:
    rng = np.random.default_rng(2)
    nb = 2000
    x = rng.uniform(-0.4, 0.4, nb)
    y = rng.uniform(-0.4, 0.4, nb)
    z = -_bowl(x, y, 0.0, 0.0, 0.25, 0.05) + rng.normal(0, 0.003, nb)
    pts = np.column_stack([x, y, z])
    return BenchReport(
        name="geometry.fusion_box_2k",
        what="Talha et al. on one box of 2,000 points (k-means, XY clustering, hulls, robust depth)",
        measured=measure(lambda: measure_box_points(pts), repeat=20),
        baseline_name="sweep period 100 ms",
        baseline=constant(0.100),
    )
