"""The fast paths of the grid chain give the results of the plain formulations they replace."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from scipy import ndimage

from edge.geometry.grid import _NEIGH8, _fill_nan, fill_nan_inplace
from edge.geometry.plane import ransac_core, ransac_plane
from edge.geometry.profile import _median_observed
from edge.geometry.region import find_seeds
from edge.geometry.shape import boundary_cells, hull_volume, lower_hull_candidates, min_area_rect, outline_polygon


def _fill_nan_dense(values: np.ndarray, valid: np.ndarray, iterations: int, min_neighbours: int) -> np.ndarray:
    out = np.where(valid, values, 0.0)
    ok = valid.copy()
    for _ in range(iterations):
        s = cv2.filter2D(out, -1, _NEIGH8, borderType=cv2.BORDER_CONSTANT)
        c = cv2.filter2D(ok.astype(np.float64), -1, _NEIGH8, borderType=cv2.BORDER_CONSTANT)
        new = (~ok) & (c >= min_neighbours - 0.5)
        if not new.any():
            break
        out[new] = s[new] / c[new]
        ok = ok | new
    return np.where(ok, out, np.nan)


@pytest.mark.parametrize("shape", [(64, 48), (7, 5), (1, 9), (9, 1)])
@pytest.mark.parametrize("gaps", [0.0, 0.03, 0.1, 0.5])
@pytest.mark.parametrize(("iterations", "min_nb"), [(2, 3), (3, 1)])
def test_gap_filling_is_bit_identical(shape: tuple[int, int], gaps: float, iterations: int, min_nb: int) -> None:
    rng = np.random.default_rng(hash((shape, gaps, iterations)) % 2**32)
    v = rng.normal(0.0, 1.0, shape) * 10 ** rng.uniform(-3, 3, shape)
    ok = rng.random(shape) >= gaps
    ref = _fill_nan_dense(v, ok, iterations, min_nb)
    np.testing.assert_array_equal(_fill_nan(v, ok, iterations, min_nb), ref)
    inplace = np.where(ok, v, np.inf)
    filled = fill_nan_inplace(inplace, ok, iterations, min_nb)
    np.testing.assert_array_equal(inplace, ref)
    expect = np.flatnonzero(np.isfinite(ref) & ~ok)
    np.testing.assert_array_equal(np.sort(filled), expect)


def _seeds_reference(depth: np.ndarray, seed_depth: float, weights: np.ndarray | None) -> list[tuple[int, int]]:
    valid = np.isfinite(depth)
    w = valid.astype(np.float64) if weights is None else np.where(valid, weights.astype(np.float64), 0.0)
    box = dict(ksize=(3, 3), normalize=False, borderType=cv2.BORDER_CONSTANT)
    num = cv2.boxFilter(np.where(valid, depth, 0.0) * w, -1, **box)
    den = cv2.boxFilter(w, -1, **box)
    sm = np.full(depth.shape, np.nan)
    ok = (den > 0) & valid
    sm[ok] = num[ok] / den[ok]
    filled = np.where(np.isfinite(sm), sm, -np.inf)
    local_max = filled >= ndimage.maximum_filter(filled, size=3, mode="constant", cval=-np.inf)
    ii, jj = np.nonzero(local_max & (filled > seed_depth))
    order = np.argsort(-filled[ii, jj], kind="stable")
    return [(int(ii[k]), int(jj[k])) for k in order]


@pytest.mark.parametrize("gaps", [0.0, 0.05, 0.5])
@pytest.mark.parametrize("weighted", [False, True])
def test_seeds_match_reference(gaps: float, weighted: bool) -> None:
    rng = np.random.default_rng(3)
    d = rng.normal(0.005, 0.01, (80, 60))
    d[rng.random(d.shape) < gaps] = np.nan
    w = rng.integers(0, 5, d.shape) if weighted else None
    assert find_seeds(d, seed_depth=0.01, weights=w) == _seeds_reference(d, 0.01, w)


def test_median_of_observed_counts() -> None:
    rng = np.random.default_rng(4)
    for n_obs_frac in (0.1, 0.5, 0.97, 1.0):
        obs = rng.random((40, 30)) < n_obs_frac
        cnt = np.where(obs, rng.integers(0, 9, obs.shape), 0).astype(np.int64)
        n_obs = int(obs.sum())
        if n_obs:
            assert _median_observed(cnt, obs, n_obs) == float(np.median(cnt[obs]))


def _bowl_mask(noise: float, kind: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(5)
    step = 0.005
    xc = (np.arange(90) + 0.5) * step
    yc = (np.arange(70) + 0.5) * step
    r2 = (xc[:, None] - 0.22) ** 2 + (yc[None, :] - 0.17) ** 2
    d = 0.05 * (1 - r2 / 0.15**2) if kind == "bowl" else np.where(r2 < 0.15**2, 0.05, 0.0)
    d = d + rng.normal(0, noise, d.shape)
    return d > 0.003, d, xc, yc


@pytest.mark.parametrize("noise", [0.0, 0.001])
@pytest.mark.parametrize("kind", ["bowl", "cylinder"])
def test_hull_volume_from_candidate_cells(noise: float, kind: str) -> None:
    mask, d, xc, yc = _bowl_mask(noise, kind)
    ri, rj = np.nonzero(mask)
    bi, bj = np.nonzero(boundary_cells(mask))
    base = np.column_stack([xc[bi], yc[bj]])
    full = hull_volume(np.column_stack([xc[ri], yc[rj]]), d[ri, rj], base_xy=base)
    keep = lower_hull_candidates(mask, d)
    if noise > 0 or kind == "cylinder":  # a noiseless bowl is strictly convex: every cell is a vertex
        assert keep.sum() < 0.5 * mask.sum()
    hi, hj = np.nonzero(keep)
    pruned = hull_volume(np.column_stack([xc[hi], yc[hj]]), d[hi, hj], base_xy=base)
    assert pruned == pytest.approx(full, rel=1e-12)


def test_rect_and_outline_of_a_crop() -> None:
    mask, _, _, _ = _bowl_mask(0.001, "bowl")
    x0, y0, step = 0.3, -0.2, 0.005
    rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
    i0, j0 = int(rows[0]) - 1, int(cols[0]) - 1
    crop = mask[i0 : rows[-1] + 2, j0 : cols[-1] + 2]
    a, b = min_area_rect(mask, x0, y0, step), min_area_rect(crop, x0, y0, step, origin_ij=(i0, j0))
    assert (a.length, a.width, a.angle_deg) == (b.length, b.width, b.angle_deg)
    np.testing.assert_array_equal(
        outline_polygon(mask, x0, y0, step), outline_polygon(crop, x0, y0, step, origin_ij=(i0, j0))
    )


def test_ransac_core_matches_ransac_plane() -> None:
    rng = np.random.default_rng(6)
    pts = np.column_stack([rng.uniform(0, 2, 5000), rng.uniform(0, 1, 5000), rng.normal(0, 0.002, 5000)])
    pts[:, 2] += 0.01 * pts[:, 0]
    w = rng.integers(1, 4, 5000).astype(np.float64)
    fit = ransac_plane(pts, threshold=0.01, rng=0, iterations=50, weights=w, max_refit_points=1000)
    plane, sigma, thr = ransac_core(
        lambda idx: (pts[idx], w[idx]), 5000, threshold=0.01, rng=0, iterations=50, max_refit_points=1000
    )
    np.testing.assert_array_equal(plane.normal, fit.plane.normal)
    assert (plane.offset, sigma, thr) == (fit.plane.offset, fit.sigma, fit.threshold)
    with pytest.raises(ValueError, match="non-finite"):
        ransac_plane(np.array([[0.0, 0, 0], [1, 0, 0], [0, np.nan, 0]]), threshold=0.01)
