"""The one interface behind which depth comes: motion (two frames and the known motion), onnx, stereo.

A depth source turns the current frame (and what else it needs) into a DepthPatch per ROI: a height or depth
map over the ROI crop, with the full-frame pixel coordinates of its cells. ``kind`` says whether the values are
metres below the fitted road plane ("metric") or a relative depth where larger means deeper ("relative").
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, Protocol

import numpy as np

from services.mono_pipeline.motion import PlanarMotion

DepthKind = Literal["metric", "relative"]
Box = tuple[int, int, int, int]  # x0, y0, x1, y1 in frame pixels (x1, y1 exclusive)


class DepthError(ValueError):
    """A depth source could not produce depth for this ROI (the reason names the ROI and the cause)."""


@dataclass
class FramePair:
    """What a depth source may use: the current frame, an earlier one and the motion between them."""

    current: np.ndarray  # (H, W) uint8 grey
    current_stamp_ns: int
    earlier: np.ndarray | None = None
    earlier_stamp_ns: int | None = None
    motion: PlanarMotion | None = None
    bgr: np.ndarray | None = None  # the current frame in colour (for learned models)


@dataclass
class DepthPatch:
    """Depth over one ROI crop.

    depth: (h, w) float32, larger = deeper (metric: metres below the fitted road plane); valid: (h, w) bool;
    box: the crop in frame pixels; scale: cells per frame pixel (1 = full resolution); inner: the ROI inside
    the crop (crop cell coordinates x0, y0, x1, y1), the rest is the ring the road plane was fitted on.
    """

    depth: np.ndarray
    valid: np.ndarray
    box: Box
    scale: float
    inner: Box
    kind: DepthKind
    plane_rms: float = 0.0  # residual of the road-plane fit on the ring (same unit as depth)

    def pixel_coords(self) -> tuple[np.ndarray, np.ndarray]:
        """Full-frame pixel coordinates (u, v) of every cell centre, each (h, w)."""
        h, w = self.depth.shape
        x0, y0 = self.box[0], self.box[1]
        u = x0 + (np.arange(w) + 0.5) / self.scale - 0.5
        v = y0 + (np.arange(h) + 0.5) / self.scale - 0.5
        uu, vv = np.meshgrid(u, v)
        return uu, vv


class DepthSource(Protocol):
    """A depth source: ``kind`` and one patch per ROI box."""

    kind: DepthKind
    needs_earlier: bool

    def patch(self, pair: FramePair, box: Box) -> DepthPatch: ...


def robust_plane(
    xs: np.ndarray, ys: np.ndarray, z: np.ndarray, iterations: int = 3, k_mad: float = 2.5
) -> tuple[np.ndarray, float]:
    """(a, b, c) of z = a + b x + c y fitted with MAD rejection (3x3 normal equations), and the inliers' rms."""
    x, y, zz = xs.astype(np.float64), ys.astype(np.float64), z.astype(np.float64)
    keep = np.ones(zz.size, bool)
    coef = np.array([float(np.median(zz)) if zz.size else 0.0, 0.0, 0.0])
    rms = 0.0
    for _ in range(iterations):
        if np.count_nonzero(keep) < 3:
            break
        a = np.column_stack([np.ones(np.count_nonzero(keep)), x[keep], y[keep]])
        ata = a.T @ a
        if abs(np.linalg.det(ata)) < 1e-9:
            coef = np.array([float(np.median(zz[keep])), 0.0, 0.0])
        else:
            coef = np.linalg.solve(ata, a.T @ zz[keep])
        r = zz - (coef[0] + coef[1] * x + coef[2] * y)
        rk = r[keep]
        rms = float(np.sqrt(np.mean(rk * rk)))
        mad = float(np.median(np.abs(rk - np.median(rk)))) * 1.4826 + 1e-9
        keep = np.abs(r) < k_mad * mad
    return coef, rms


def ring_sample(
    shape: tuple[int, int], inner: Box, valid: np.ndarray | None, max_cells: int = 3000
) -> tuple[np.ndarray, np.ndarray]:
    """Row and column indices of (a regular subsample of) the valid cells outside ``inner`` (all valid cells
    when the ring is too small)."""
    h, w = shape
    step = max(1, int(math.sqrt(h * w / max_cells)))
    ii, jj = np.mgrid[0:h:step, 0:w:step]
    x0, y0, x1, y1 = inner
    ring = ~((jj >= x0) & (jj < x1) & (ii >= y0) & (ii < y1))
    ok = valid[ii, jj] if valid is not None else np.ones(ii.shape, bool)
    sel = ring & ok
    if np.count_nonzero(sel) < 12:
        sel = ok
    return ii[sel], jj[sel]


def fit_plane_ring(values: np.ndarray, valid: np.ndarray, inner: Box, iterations: int = 3) -> tuple[np.ndarray, float]:
    """Fit a + b x + c y to the valid cells outside ``inner`` (robustly, on a subsample of at most a few
    thousand cells) and return (plane over the crop, rms of the inliers)."""
    h, w = values.shape
    ii, jj = ring_sample((h, w), inner, valid)
    if ii.size < 3:
        raise DepthError("too few valid cells to fit the road plane")
    coef, rms = robust_plane(jj, ii, values[ii, jj], iterations)
    rows = np.arange(h, dtype=np.float64)[:, None]
    cols = np.arange(w, dtype=np.float64)[None, :]
    return coef[0] + coef[1] * cols + coef[2] * rows, rms
