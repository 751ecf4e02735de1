"""Talha et al. fusion measurements: projection, box selection, k-means on elevation, hull area and volume."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from geometry_synth import Shape

from edge.geometry.errors import GeometryError
from edge.geometry.fusion_measure import (
    kmeans_1d,
    largest_xy_cluster,
    measure_box_points,
    points_in_box,
    project_points,
)

K = np.array([[1000.0, 0, 640], [0, 1000.0, 360], [0, 0, 1]])


def _camera_looking_down(height: float = 1.5) -> np.ndarray:
    """LiDAR/vehicle frame (z up) -> camera frame (z forward = straight down, x right, y down)."""
    T = np.eye(4)
    T[:3, :3] = np.array([[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
    T[:3, 3] = [0.0, 0.0, height]
    return T


def test_projection_matches_pinhole_and_opencv() -> None:
    pts = np.array([[0.0, 0.0, 0.0], [0.1, -0.2, 0.0], [0.0, 0.0, 3.0]])
    uv, front = project_points(pts, _camera_looking_down(), K)
    assert front.tolist() == [True, True, False]  # the last point is above the camera
    assert uv[0] == pytest.approx([640.0, 360.0])
    # x forward 0.1 -> image up (v smaller); y left -0.2 (to the right) -> u larger
    assert uv[1] == pytest.approx([640 + 1000 * 0.2 / 1.5, 360 - 1000 * 0.1 / 1.5])
    assert np.isnan(uv[2]).all()
    dist = np.array([-0.2, 0.05, 0.001, -0.001, 0.0])
    uvd, _ = project_points(pts[:2], _camera_looking_down(), K, dist)
    T = _camera_looking_down()
    ref, _ = cv2.projectPoints(pts[:2], cv2.Rodrigues(T[:3, :3])[0], T[:3, 3], K, dist)
    assert uvd == pytest.approx(ref.reshape(-1, 2))
    with pytest.raises(GeometryError, match="4 x 4"):
        project_points(pts, np.eye(3), K)


def test_kmeans_and_xy_cluster() -> None:
    v = np.r_[np.zeros(50), np.full(20, -0.05)] + np.linspace(0, 1e-3, 70)
    labels, centres = kmeans_1d(v)
    assert centres[0] == pytest.approx(-0.05, abs=1e-3) and centres[1] == pytest.approx(0.0, abs=1e-3)
    assert (labels[50:] == 0).all() and (labels[:50] == 1).all()
    xy = np.r_[np.random.default_rng(0).uniform(0, 0.1, (100, 2)), [[5.0, 5.0], [5.01, 5.0]]]
    keep = largest_xy_cluster(xy, 0.05)
    assert keep[:100].all() and not keep[100:].any()


def _box_scene(noise: float, seed: int = 0) -> tuple[np.ndarray, Shape]:
    bowl = Shape("paraboloid", 0.25, 0.05)
    rng = np.random.default_rng(seed)
    n = 6000
    x, y = rng.uniform(-0.6, 0.6, n), rng.uniform(-0.6, 0.6, n)
    z = -bowl.depth_at(np.hypot(x, y)) + rng.normal(0, noise, n)
    stray = np.column_stack([[0.55, 0.56], [0.55, 0.55], [-0.06, -0.06]])  # a deep stray pair far away
    return np.r_[np.column_stack([x, y, z]), stray], bowl


def test_box_measurement_in_the_image() -> None:
    pts, bowl = _box_scene(0.002)
    uv, front = project_points(pts, _camera_looking_down(), K)
    inbox = points_in_box(uv, front, (640 - 250, 360 - 250, 640 + 250, 360 + 250))
    assert 0.3 * len(pts) < inbox.sum() < 0.5 * len(pts)  # (0.75 m / 1.2 m)^2 of the patch
    m = measure_box_points(pts[inbox])
    assert m is not None
    # k-means splits at about half depth: the pothole cluster is the part deeper than ~25 mm
    assert abs(m.depth_max_m - bowl.depth) < 2e-3
    assert m.severity_fhwa == "moderate"
    assert m.area_m2 < bowl.area and m.n_pothole > 100
    assert m.volume_hull_m3 > 0 and m.volume_grid_m3 > 0
    # both volumes measure the same cap; the hull is the larger (noise and the lid)
    assert m.volume_hull_m3 == pytest.approx(m.volume_grid_m3, rel=0.25)


def test_stray_points_dropped_and_flat_box_is_none() -> None:
    pts, _ = _box_scene(0.0)
    m = measure_box_points(pts)
    assert m is not None and not m.pothole_mask[-2:].any()
    rng = np.random.default_rng(1)
    flat = np.column_stack([rng.uniform(0, 1, 2000), rng.uniform(0, 1, 2000), rng.normal(0, 0.002, 2000)])
    assert measure_box_points(flat) is None
    with pytest.raises(GeometryError):
        measure_box_points(np.zeros((1, 3)))
    with pytest.raises(GeometryError, match="surface"):
        measure_box_points(pts, surface="median")


def test_plane_surface_on_a_sloped_road() -> None:
    pts, bowl = _box_scene(0.001)
    sloped = pts.copy()
    sloped[:, 2] += 0.03 * sloped[:, 0]  # 3 % cross-fall
    m = measure_box_points(sloped, surface="plane")
    assert m is not None and abs(m.depth_max_m - bowl.depth) < 3e-3
