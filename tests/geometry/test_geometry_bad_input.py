"""Bad input: a clear "no pothole" result or a GeometryError (a ValueError) naming what was wrong."""

from __future__ import annotations

import numpy as np
import pytest

from edge.geometry.errors import DegenerateCloudError, EmptyCloudError, GeometryError
from edge.geometry.profile import measure_cloud, measure_grid


def test_empty() -> None:
    with pytest.raises(EmptyCloudError, match="0 finite points"):
        measure_cloud(np.zeros((0, 3)))


def test_all_nan() -> None:
    with pytest.raises(EmptyCloudError, match="non-finite dropped"):
        measure_cloud(np.full((100, 3), np.nan))


def test_single_point() -> None:
    with pytest.raises(EmptyCloudError, match="1 finite points"):
        measure_cloud(np.array([[1.0, 2.0, 3.0]]))


def test_coincident_points() -> None:
    with pytest.raises(DegenerateCloudError, match="coincide"):
        measure_cloud(np.ones((50, 3)))


def test_collinear() -> None:
    t = np.linspace(0, 1, 500)
    with pytest.raises(DegenerateCloudError, match="collinear"):
        measure_cloud(np.column_stack([t, 2 * t, -t]))


def test_wrong_shape() -> None:
    with pytest.raises(GeometryError, match=r"\(N, 3\)"):
        measure_cloud(np.zeros((10, 2)))
    assert issubclass(GeometryError, ValueError)


def test_plane_without_pothole() -> None:
    rng = np.random.default_rng(0)
    pts = np.column_stack([rng.uniform(0, 2, 20000), rng.uniform(0, 1, 20000), rng.normal(0, 0.002, 20000)])
    res = measure_cloud(pts, up=np.array([0, 0, 1.0]))
    assert res.potholes == []
    assert "no pothole" in res.reason


def test_bump_is_not_a_pothole() -> None:
    rng = np.random.default_rng(1)
    x, y = rng.uniform(-1, 1, 20000), rng.uniform(-1, 1, 20000)
    z = np.clip(0.05 * (1 - (x**2 + y**2) / 0.09), 0, None)  # a speed-hump-like dome
    assert measure_cloud(np.column_stack([x, y, z]), up=np.array([0, 0, 1.0])).potholes == []


def test_nan_rows_are_dropped_not_fatal() -> None:
    rng = np.random.default_rng(2)
    pts = np.column_stack([rng.uniform(0, 1, 5000), rng.uniform(0, 1, 5000), np.zeros(5000)])
    pts[::10] = np.nan
    assert measure_cloud(pts).potholes == []


def test_zero_up_vector() -> None:
    rng = np.random.default_rng(3)
    pts = rng.uniform(0, 1, (100, 3))
    with pytest.raises(GeometryError, match="up"):
        measure_cloud(pts, up=np.zeros(3))


def test_bad_grid_inputs() -> None:
    with pytest.raises(EmptyCloudError, match="observed cells"):
        measure_grid(np.zeros((5, 5)), np.zeros((5, 5), bool), step_m=0.01)
    with pytest.raises(GeometryError, match="shape"):
        measure_grid(np.zeros((5, 5)), np.ones((4, 5), bool), step_m=0.01)
    with pytest.raises(GeometryError, match="step"):
        measure_grid(np.zeros((5, 5)), np.ones((5, 5), bool), step_m=0.0)
    row = np.zeros((5, 5), bool)
    row[2] = True
    with pytest.raises(DegenerateCloudError, match="one grid row"):
        measure_grid(np.zeros((5, 5)), row, step_m=0.01)
    with pytest.raises(GeometryError, match="grid_m"):
        measure_cloud(np.random.default_rng(0).uniform(0, 1, (100, 3)), grid_m=0)
