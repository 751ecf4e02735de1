"""Sliding road-plane fits: the intact road under every cell, from a plane fitted to the cells around it.

One plane cannot hold a crowned road (2 % each way from the centre line) or a grade change over a window of
several metres, so every cell gets its own plane: weighted least squares z = c0 + cx (x - x_c) + cy (y - y_c)
over the square of ``box_m`` around it, evaluated at the cell (c0). The sums are box filters of the moment
images (9 of them), so the cost is a few box filters whatever the box size. Like RANSAC + refit, the first fit
uses every observed cell, the next ones only the cells within the inlier band of the previous fit (a pothole's
cells, a hump or a kerb drop out), so the plane is the road's, not the pothole's. Over a convex crown the local
average lies below the ridge, so the crown never reads as a hole.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class BackgroundConfig:
    box_m: float = 2.6
    passes: int = 3
    below_m: float = 0.006  # a cell this far below the previous fit (or 3 sigma) is not road
    above_m: float = 0.015
    weight_cap: int = 6  # a cell's weight: min(count, cap)
    min_support: float = 0.15  # share of the box that must hold road cells


def _box(a: np.ndarray, k: int) -> np.ndarray:
    return cv2.boxFilter(a, cv2.CV_64F, (k, k), normalize=False, borderType=cv2.BORDER_CONSTANT)


def road_surface(
    mean: np.ndarray,
    count: np.ndarray,
    step: float,
    cfg: BackgroundConfig | None = None,
    init: np.ndarray | None = None,
    sigma_band: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """(road height under every cell (NaN where unsupported), the final inlier mask). ``init``: the cells the
    first fit uses (default: every observed cell); ``sigma_band``: widen the inlier band to 3 sigma of the
    residuals (off: the band is exactly below_m .. above_m)."""
    c = cfg or BackgroundConfig()
    k = max(3, round(c.box_m / step) | 1)
    m, n = mean.shape
    obs = (count > 0) & np.isfinite(mean)
    z = np.where(obs, mean, 0.0)
    w0 = np.minimum(count, c.weight_cap).astype(np.float64) * obs
    xi = np.arange(m, dtype=np.float64)[:, None] * np.ones((1, n))  # cell units: well conditioned
    yj = np.ones((m, 1)) * np.arange(n, dtype=np.float64)[None, :]
    inl = obs.copy() if init is None else obs & init
    bg = np.full(mean.shape, np.nan)
    min_w = c.min_support * k * k
    for _ in range(c.passes):
        w = w0 * inl
        s = _box(w, k)
        sx = _box(w * xi, k) - xi * s
        sy = _box(w * yj, k) - yj * s
        sxx = _box(w * xi * xi, k) - 2 * xi * _box(w * xi, k) + xi * xi * s
        syy = _box(w * yj * yj, k) - 2 * yj * _box(w * yj, k) + yj * yj * s
        bx, by = _box(w * xi, k), _box(w * yj, k)
        sxy = _box(w * xi * yj, k) - xi * by - yj * bx + xi * yj * s
        wz = w * z
        sz = _box(wz, k)
        sxz = _box(wz * xi, k) - xi * sz
        syz = _box(wz * yj, k) - yj * sz
        det = s * (sxx * syy - sxy * sxy) - sx * (sx * syy - sxy * sy) + sy * (sx * sxy - sxx * sy)
        num = sz * (sxx * syy - sxy * sxy) - sx * (sxz * syy - sxy * syz) + sy * (sxz * sxy - sxx * syz)
        with np.errstate(invalid="ignore", divide="ignore"):
            bg = num / det
        bg[(s < min_w) | ~np.isfinite(bg) | (np.abs(det) < 1e-9)] = np.nan
        r = mean - bg
        good = obs & np.isfinite(r)
        if np.count_nonzero(good) < 9:
            break
        sigma = 1.4826 * float(np.median(np.abs(r[good & inl]))) if (good & inl).any() and sigma_band else 0.0
        inl = good & (r > -max(c.below_m, 3 * sigma)) & (r < max(c.above_m, 3 * sigma))
    return bg, inl
