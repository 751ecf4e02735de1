"""A nearly unbiased maximum depth.

The maximum of noisy points - or of small-cell means - is biased high by about two sigma. Here the
deepest place is located on a smoothed field and the depth there is read from a weighted quadratic
surface fitted (with one round of outlier trimming) to the nearest ``min_points`` points around it:
noise averages over many points, and the quadratic term keeps a bowl's curvature from biasing it low.
"""

from __future__ import annotations

import cv2
import numpy as np
from scipy.spatial import cKDTree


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

    A square window holding about ``min_points`` points slides over the region; among the windows
    mostly inside it (support >= 60 % of the target, else the best supported), the deepest by weighted
    mean is picked and the depth is the trimmed quadratic fit to that window's cells, read at its
    centre. Returns (depth, centre cell).
    """
    m = mask & np.isfinite(depth)
    if not m.any():
        return float("nan"), (0, 0)
    w_all = np.where(m, np.maximum(count, 1), 0).astype(np.float64)
    per_cell = float(np.median(w_all[m]))
    half = int(np.clip(np.ceil(0.5 * (np.sqrt(max(min_points, 1) / per_cell) - 1)), 0, 50))
    size = 2 * half + 1
    d_m = np.where(m, depth, 0.0)
    num = cv2.boxFilter(d_m * w_all, -1, (size, size), normalize=False, borderType=cv2.BORDER_CONSTANT)
    den = cv2.boxFilter(w_all, -1, (size, size), normalize=False, borderType=cv2.BORDER_CONSTANT)
    den_m = np.where(m, den, 0.0)
    need = min(0.6 * min_points, 0.6 * float(den_m.max()))
    cand = m & (den_m >= need)
    sm = np.full(depth.shape, -np.inf)
    sm[cand] = num[cand] / den[cand]
    ci, cj = divmod(int(np.argmax(sm)), depth.shape[1])
    i0, i1 = max(ci - half, 0), min(ci + half + 1, depth.shape[0])
    j0, j1 = max(cj - half, 0), min(cj + half + 1, depth.shape[1])
    wi, wj = np.nonzero(m[i0:i1, j0:j1])
    wi, wj = wi + i0, wj + j0
    dx = (wi - ci).astype(np.float64) * step
    dy = (wj - cj).astype(np.float64) * step
    val = quadratic_value_at_origin(dx, dy, depth[wi, wj], w_all[wi, wj])
    return val, (ci, cj)


def max_depth_points(xy: np.ndarray, d: np.ndarray, *, min_points: int = 150) -> tuple[float, int]:
    """Robust maximum depth of scattered points: returns (depth, index of the point where it is)."""
    n = d.shape[0]
    if n == 0:
        return float("nan"), -1
    if n < 10:
        idx = int(np.argmax(d))
        return float(np.mean(np.sort(d)[-max(1, n // 2) :])), idx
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
