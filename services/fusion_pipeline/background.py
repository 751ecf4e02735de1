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

from services.fusion_pipeline.robust import median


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
    # cell coordinates (cell units: well conditioned) as a column and a row, broadcast over the window; the
    # products are formed into two scratch arrays (the same operations in the same order, fewer allocations)
    xi = np.arange(m, dtype=np.float64)[:, None]
    yj = np.arange(n, dtype=np.float64)[None, :]
    xx, yy, xy = xi * xi, yj * yj, xi * yj  # the same in every pass
    x2, y2 = 2 * xi, 2 * yj
    inl = obs.copy() if init is None else obs & init
    bg = np.full(mean.shape, np.nan)
    min_w = c.min_support * k * k
    t = np.empty(mean.shape)
    u = np.empty(mean.shape)
    for _ in range(c.passes):
        w = w0 * inl
        wx, wy = w * xi, w * yj
        s = _box(w, k)
        bx, by = _box(wx, k), _box(wy, k)  # each box filter once (each is used three times)
        sx = bx - np.multiply(xi, s, out=t)
        sy = by - np.multiply(yj, s, out=t)
        sxx = _box(np.multiply(wx, xi, out=t), k)  # - 2 xi bx + xx s
        sxx -= np.multiply(x2, bx, out=t)
        sxx += np.multiply(xx, s, out=t)
        syy = _box(np.multiply(wy, yj, out=t), k)  # - 2 yj by + yy s
        syy -= np.multiply(y2, by, out=t)
        syy += np.multiply(yy, s, out=t)
        sxy = _box(np.multiply(wx, yj, out=t), k)  # - xi by - yj bx + xy s
        sxy -= np.multiply(xi, by, out=t)
        sxy -= np.multiply(yj, bx, out=t)
        sxy += np.multiply(xy, s, out=t)
        wz = np.multiply(w, z, out=w)
        sz = _box(wz, k)
        sxz = _box(np.multiply(wz, xi, out=t), k)
        sxz -= np.multiply(xi, sz, out=t)
        syz = _box(np.multiply(wz, yj, out=t), k)
        syz -= np.multiply(yj, sz, out=t)
        cof = sxx * syy
        cof -= np.multiply(sxy, sxy, out=t)
        # det = s cof - sx (sx syy - sxy sy) + sy (sx sxy - sxx sy)
        det = s * cof
        np.multiply(sx, syy, out=u)
        u -= np.multiply(sxy, sy, out=t)
        det -= np.multiply(u, sx, out=u)
        np.multiply(sx, sxy, out=u)
        u -= np.multiply(sxx, sy, out=t)
        det += np.multiply(u, sy, out=u)
        # num = sz cof - sx (sxz syy - sxy syz) + sy (sxz sxy - sxx syz)
        num = np.multiply(sz, cof, out=cof)
        np.multiply(sxz, syy, out=u)
        u -= np.multiply(sxy, syz, out=t)
        num -= np.multiply(u, sx, out=u)
        np.multiply(sxz, sxy, out=u)
        u -= np.multiply(sxx, syz, out=t)
        num += np.multiply(u, sy, out=u)
        with np.errstate(invalid="ignore", divide="ignore"):
            bg = num / det
        bg[(s < min_w) | ~np.isfinite(bg) | (np.abs(det) < 1e-9)] = np.nan
        r = mean - bg
        good = obs & np.isfinite(r)
        if np.count_nonzero(good) < 9:
            break
        sigma = 1.4826 * median(np.abs(r[good & inl])) if (good & inl).any() and sigma_band else 0.0
        inl = good & (r > -max(c.below_m, 3 * sigma)) & (r < max(c.above_m, 3 * sigma))
    return bg, inl
