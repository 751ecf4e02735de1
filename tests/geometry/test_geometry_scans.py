"""The real laser scans of pothole casts (../shared/data/potholes3d, Fan et al.), through the 3D-profile chain.

A cast is the pothole's inverse, scanned standing on its flat (road-level) face on the turntable at z = 0
(millimetres): so the pothole surface is z' = -z and the road is the plane z' = 0. Each scan gives one
pothole; its grid volume S * sum(d_k) agrees within 3 % with an independent integral: a Delaunay
triangulation of the raw points inside the same outline (triangles whose centroid falls in the region).
Run with ``-s`` to print the table.
"""

from __future__ import annotations

import functools

import numpy as np
import pytest
from datapath import test_data

from edge.geometry.cloud_io import read_cloud
from edge.geometry.profile import ProfileResult, measure_cloud
from edge.geometry.shape import triangulated_volume

SCANS = ["model_1.ply", "model_2.ply", "model_3.ply", "model_4.ply"]
MAX_Z_MM = {"model_1.ply": 23.9, "model_2.ply": 26.5, "model_3.ply": 25.3, "model_4.ply": 25.4}  # README


@functools.lru_cache(maxsize=4)
def measure_scan(name: str) -> tuple[ProfileResult, np.ndarray, float, float]:
    cloud = read_cloud(test_data("potholes3d", "tcyb2021_model3", "gt", name))
    pts = cloud.points * 1e-3
    pts[:, 2] = -pts[:, 2]
    res = measure_cloud(pts, road_plane=(np.array([0.0, 0.0, 1.0]), 0.0))
    assert res.alignment is not None and res.grid is not None and len(res.potholes) == 1
    g, p = res.grid, res.potholes[0]
    q = res.alignment.to_aligned(pts)
    m, n = g.shape

    def cell_of(xy: np.ndarray) -> np.ndarray:
        i = np.clip(((xy[:, 0] - g.x0) / g.step).astype(int), 0, m - 1)
        j = np.clip(((xy[:, 1] - g.y0) / g.step).astype(int), 0, n - 1)
        return np.asarray(p.mask[i, j])

    inside = cell_of(q[:, :2])
    v_tri, a_tri = triangulated_volume(q[inside, :2], -q[inside, 2], keep=cell_of)
    return res, pts, v_tri, a_tri


@pytest.mark.data
@pytest.mark.parametrize("name", SCANS)
def test_scan_segmented_and_volumes_agree(name: str) -> None:
    res, _pts, v_tri, _ = measure_scan(name)
    p = res.potholes[0]
    assert abs(p.volume_m3 - v_tri) / v_tri < 0.03
    # the robust maximum depth sits just under the scan's single highest point
    assert MAX_Z_MM[name] - 1.0 < p.depth_max_m * 1000 <= MAX_Z_MM[name] + 0.05
    assert 0.85 < p.observed_fraction <= 1.0
    # hull and grid disagree, and by how much is part of the report (a cast is not a convex dome)
    assert p.volume_hull_m3 > p.volume_m3


@pytest.mark.data
def test_print_scan_table() -> None:
    rows = []
    for name in SCANS:
        res, pts, v_tri, _a_tri = measure_scan(name)
        p = res.potholes[0]
        rows.append(
            f"{name:12s} {len(pts):7d} {res.step_m * 1e3:6.3f} {p.depth_max_m * 1e3:8.2f} {MAX_Z_MM[name]:6.1f} "
            f"{p.depth_mean_m * 1e3:8.2f} {p.area_m2 * 1e6:9.0f} {p.length_m * 1e3:6.1f} {p.width_m * 1e3:6.1f} "
            f"{p.volume_m3 * 1e6:9.2f} {v_tri * 1e6:9.2f} {(p.volume_m3 - v_tri) / v_tri * 100:+6.2f} "
            f"{p.volume_hull_m3 * 1e6:9.2f} {(p.volume_hull_m3 - p.volume_m3) / p.volume_m3 * 100:+6.1f}"
        )
    print()
    print(
        f"{'scan':12s} {'points':>7s} {'stepmm':>6s} {'dmax_mm':>8s} {'maxz':>6s} {'dmean_mm':>8s} {'area_mm2':>9s} "
        f"{'L_mm':>6s} {'W_mm':>6s} {'Vgrid_cc':>9s} {'Vtri_cc':>9s} {'diff%':>6s} {'Vhull_cc':>9s} {'hull%':>6s}"
    )
    print("\n".join(rows))
