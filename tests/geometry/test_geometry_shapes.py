"""Analytic potholes on tilted, noisy roads with outliers: depth, area and volume within derived tolerances.

Tolerances (step = grid step, sigma_c = per-cell noise, tau = region threshold, P = perimeter at tau):
* The region is {depth > tau}, so the reference is the exact area A_tau and volume V_tau of that part.
* Area: a boundary cell is in or out by its mean, so |A - A_tau| <= P (step / 2 + 2 sigma_c / s_b), s_b =
  the wall slope at tau (a noisy cell mean moves the boundary by sigma_c / s_b).
* Volume: the boundary cells' errors (at most step^2 x their depth, about tau + 2 sigma_c, plus the
  pixelisation of a steep wall, which cancels to within ~25 % around the ring) and the noise of the sum:
  |V - V_tau| <= (P / step) step^2 (tau + 2 sigma_c) + 0.25 P step h_wall / 2 + 4 sigma_c step^2 sqrt(cells).
* Max depth: flat bottoms and bowls within 0.6 mm noiseless, bias < 1 mm at 2 mm noise (mean over seeds);
  a cone's tip is sharper than any fit window: within slope x (window half-width + step) + 0.5 mm.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from geometry_synth import Shape, boundary_slope, road_cloud, truth_above

from edge.geometry.profile import measure_cloud

SHAPES = [
    Shape("cylinder", 0.25, 0.05),
    Shape("paraboloid", 0.25, 0.05),
    Shape("cone", 0.25, 0.05),
    Shape("flat", 0.25, 0.05, wall=0.03),
]


def _check(shape: Shape, noise: float, outliers: float, seed: int) -> float:
    pts, R = road_cloud(
        [(shape, 0.1, -0.05)],
        noise=noise,
        outliers=outliers,
        tilt_deg=6,
        azimuth_deg=35,
        offset=(2.0, -1.0, -1.7),
        seed=seed,
    )
    res = measure_cloud(pts, up=R[:, 2])
    assert len(res.potholes) == 1, res.reason
    p = res.potholes[0]
    step, tau, sc = res.step_m, res.threshold_m, res.sigma_cell_m
    a_tau, v_tau, perim = truth_above(shape, tau)
    s_b = boundary_slope(shape, tau)
    tol_a = perim * (step / 2 + 2 * sc / s_b) + 1e-9
    h_wall = shape.depth if shape.kind in ("cylinder", "flat") else 0.0
    tol_v = perim * step * (tau + 2 * sc) + 0.25 * perim * step * h_wall / 2 + 4 * sc * step**2 * math.sqrt(p.n_cells)
    assert abs(p.area_m2 - a_tau) <= tol_a, (shape.kind, p.area_m2, a_tau, tol_a)
    assert abs(p.volume_m3 - v_tau) <= tol_v, (shape.kind, p.volume_m3, v_tau, tol_v)
    # the mean depth is volume / area by definition
    assert p.depth_mean_m == pytest.approx(p.volume_m3 / p.area_m2)
    # plan dimensions: the minimum-area rectangle of a disc of radius r_tau, to a cell and a boundary shift
    d_tau = 2 * math.sqrt(a_tau / math.pi)
    assert abs(p.length_m - d_tau) <= 2.5 * step + 4 * sc / s_b
    assert abs(p.width_m - d_tau) <= 2.5 * step + 4 * sc / s_b
    # the centroid, back in the input frame, is the pothole's centre on the road
    centre = np.array([0.1, -0.05, 0.0]) @ R.T + np.array([2.0, -1.0, -1.7])
    assert np.linalg.norm(p.centroid_xyz - centre) < 2 * step
    err = p.depth_max_m - shape.depth
    if shape.kind == "cone":
        half_window = 0.5 * math.sqrt(400 * step * step * 2)  # generous: the largest window used
        assert abs(err) <= shape.depth / shape.radius * (half_window + step) + 5e-4
    elif noise == 0:
        assert abs(err) <= 6e-4, (shape.kind, err)
    else:
        assert abs(err) <= 1.5e-3, (shape.kind, err)
    return err


@pytest.mark.parametrize("shape", SHAPES, ids=lambda s: s.kind)
def test_noiseless_tilted(shape: Shape) -> None:
    _check(shape, 0.0, 0.0, seed=1)


@pytest.mark.parametrize("shape", SHAPES, ids=lambda s: s.kind)
def test_noise_and_outliers(shape: Shape) -> None:
    errs = [_check(shape, 0.002, 0.005, seed=s) for s in range(3)]
    if shape.kind != "cone":
        assert abs(float(np.mean(errs))) < 1e-3, errs  # the maximum depth is nearly unbiased


def test_two_potholes_in_one_grid() -> None:
    a, b = Shape("paraboloid", 0.2, 0.04), Shape("cylinder", 0.15, 0.03)
    pts, R = road_cloud([(a, -0.5, 0.2), (b, 0.55, -0.3)], noise=0.002, tilt_deg=3, seed=4)
    res = measure_cloud(pts, up=R[:, 2])
    assert len(res.potholes) == 2
    by_x = sorted(res.potholes, key=lambda p: float((p.centroid_xyz @ R)[0]))
    assert by_x[0].depth_max_m == pytest.approx(0.04, abs=1.5e-3)
    assert by_x[1].depth_max_m == pytest.approx(0.03, abs=1.5e-3)
    assert by_x[0].severity_fhwa == "moderate" and by_x[1].severity_fhwa == "moderate"
    assert not (by_x[0].mask & by_x[1].mask).any()


def test_hull_and_grid_volume_side_by_side() -> None:
    """Exact for a concave depth (bowl); the hull overfills a non-convex pothole (two bowls joined)."""
    bowl = Shape("paraboloid", 0.25, 0.05)
    pts, R = road_cloud([(bowl, 0.0, 0.0)], seed=2)
    p = measure_cloud(pts, up=R[:, 2]).potholes[0]
    assert p.volume_hull_m3 == pytest.approx(p.volume_m3, rel=0.03)
    two = [(Shape("paraboloid", 0.2, 0.05), -0.15, 0.0), (Shape("paraboloid", 0.2, 0.05), 0.15, 0.0)]
    pts, R = road_cloud(two, seed=3)
    res = measure_cloud(pts, up=R[:, 2])
    assert len(res.potholes) == 1  # they overlap: one region
    p = res.potholes[0]
    assert p.volume_hull_m3 > 1.1 * p.volume_m3


def test_outline_area_and_mask_iou() -> None:
    from edge.geometry.shape import mask_iou, polygon_area

    shape = Shape("cylinder", 0.25, 0.05)
    pts, R = road_cloud([(shape, 0.0, 0.0)], seed=5)
    res = measure_cloud(pts, up=R[:, 2])
    p = res.potholes[0]
    # the outline runs through the boundary cells' centres: half a cell inside the region's edge
    assert polygon_area(p.outline_xy) == pytest.approx(p.area_m2 - 0.5 * 2 * math.pi * 0.25 * res.step_m, rel=0.02)
    # IoU against the analytic disc on the same grid
    assert res.grid is not None and res.alignment is not None
    xc, yc = res.grid.centres()
    X, Y = np.meshgrid(xc, yc, indexing="ij")
    centre = res.alignment.to_aligned(np.zeros((1, 3)) @ R.T)[0]
    truth = np.hypot(X - centre[0], Y - centre[1]) <= 0.25
    assert mask_iou(p.mask, truth) > 0.93
    assert mask_iou(truth, truth) == 1.0
