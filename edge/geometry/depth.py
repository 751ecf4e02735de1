"""A nearly unbiased maximum depth.

The maximum of noisy points - or of small-cell means - is biased high by about two sigma. Here the
deepest place is located on a smoothed field and the depth there is read from a weighted quadratic
surface fitted (with one round of outlier trimming) to the nearest ``min_points`` points around it:
noise averages over many points, and the quadratic term keeps a bowl's curvature from biasing it low.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from edge.geometry.region import smooth_depth


def _quad_design(dx: np.ndarray, dy: np.ndarray) -> np.ndarray:
    return np.column_stack([np.ones_like(dx), dx, dy, dx * dx, dx * dy, dy * dy])


def quadratic_value_at_origin(dx: np.ndarray, dy: np.ndarray, d: np.ndarray, w: np.ndarray) -> float:
    """Weighted least-squares quadratic in (dx, dy), trimmed once at 4 sigma; its value at (0, 0)."""
    if d.size < 10 or np.ptp(dx) == 0 or np.ptp(dy) == 0:
        return float(np.average(d, weights=w))
    scale = float(max(np.abs(dx).max(), np.abs(dy).max()))
    A = _quad_design(dx / scale, dy / scale)
    keep = np.ones(d.size, dtype=bool)
    coef = np.zeros(6)
    for _ in range(2):
        sw = np.sqrt(w[keep])
        coef, *_ = np.linalg.lstsq(A[keep] * sw[:, None], d[keep] * sw, rcond=None)
        res = d - A @ coef
        sig = 1.4826 * float(np.median(np.abs(res[keep])))
        new = np.abs(res) <= max(4.0 * sig, 1e-12)
        if new.sum() < 10 or np.array_equal(new, keep):
            break
        keep = new
    return float(coef[0])


def max_depth_grid(
    depth: np.ndarray, count: np.ndarray, mask: np.ndarray, step: float, *, min_points: int = 150
) -> tuple[float, tuple[int, int]]:
    """Robust maximum depth of a region of a depth grid (cells weighted by their point count).

    Returns (depth, cell where it is). The locating window holds about ``min_points / 4`` points and
    the fit uses the region cells nearest to it holding about ``min_points`` points.
    """
    m = mask & np.isfinite(depth)
    w_all = np.where(m, np.maximum(count, 1), 0).astype(np.float64)
    total = float(w_all.sum())
    if total == 0:
        return float("nan"), (0, 0)
    per_cell = float(np.median(w_all[m]))
    half = int(np.clip(np.ceil(0.5 * (np.sqrt(max(min_points / 4.0, 1.0) / per_cell) - 1)), 0, 50))
    d_m = np.where(m, depth, np.nan)
    sm = smooth_depth(d_m, w_all, size=2 * half + 1) if half > 0 else d_m
    sm = np.where(m, sm, -np.inf)
    flat = int(np.argmax(sm))
    ci, cj = divmod(flat, depth.shape[1])
    ii, jj = np.nonzero(m)
    r2 = (ii - ci) ** 2 + (jj - cj) ** 2
    order = np.argsort(r2, kind="stable")
    csum = np.cumsum(w_all[ii[order], jj[order]])
    k = int(np.searchsorted(csum, min_points)) + 1
    sel = order[: max(k, 1)]
    dx = (ii[sel] - ci).astype(np.float64) * step
    dy = (jj[sel] - cj).astype(np.float64) * step
    val = quadratic_value_at_origin(dx, dy, depth[ii[sel], jj[sel]], w_all[ii[sel], jj[sel]])
    return val, (ci, cj)


def max_depth_points(xy: np.ndarray, d: np.ndarray, *, min_points: int = 150) -> tuple[float, int]:
    """Robust maximum depth of scattered points: returns (depth, index of the point where it is)."""
    n = d.shape[0]
    if n == 0:
        return float("nan"), -1
    if n < 10:
        idx = int(np.argmax(d))
        return float(np.mean(np.sort(d)[-max(1, n // 2):])), idx
    tree = cKDTree(xy)
    k_loc = int(np.clip(min_points // 4, 3, n))
    _, nn = tree.query(xy, k=k_loc)
    nn = np.asarray(nn).reshape(n, -1)
    loc = int(np.argmax(d[nn].mean(axis=1)))
    k_fit = int(min(min_points, n))
    _, nbr = tree.query(xy[loc], k=k_fit)
    nbr = np.atleast_1d(nbr)
    dx = xy[nbr, 0] - xy[loc, 0]
    dy = xy[nbr, 1] - xy[loc, 1]
    return quadratic_value_at_origin(dx, dy, d[nbr], np.ones(nbr.size)), loc
