"""The one interface behind which depth comes: motion (two frames and the known motion), onnx, stereo.

A depth source turns the current frame (and what else it needs) into a DepthPatch per ROI: a height or depth
map over the ROI crop, with the full-frame pixel coordinates of its cells. ``kind`` says whether the values are
metres below the fitted road plane ("metric") or a relative depth where larger means deeper ("relative").
"""

from __future__ import annotations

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


def fit_plane_ring(values: np.ndarray, valid: np.ndarray, inner: Box, iterations: int = 3) -> tuple[np.ndarray, float]:
    """Fit a + b x + c y to the valid cells outside ``inner`` (robustly) and return (plane over the crop, rms)."""
    h, w = values.shape
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    ring = valid.copy()
    x0, y0, x1, y1 = inner
    ring[y0:y1, x0:x1] = False
    if np.count_nonzero(ring) < 12:
        ring = valid.copy()
    if np.count_nonzero(ring) < 3:
        raise DepthError("too few valid cells to fit the road plane")
    sel = ring.ravel()
    a = np.column_stack([np.ones(h * w), xx.ravel(), yy.ravel()])[sel]
    z = values.ravel()[sel].astype(np.float64)
    keep = np.ones(z.size, bool)
    coef = np.zeros(3)
    rms = 0.0
    for _ in range(iterations):
        coef, *_ = np.linalg.lstsq(a[keep], z[keep], rcond=None)
        r = z - a @ coef
        mad = float(np.median(np.abs(r[keep] - np.median(r[keep])))) * 1.4826 + 1e-9
        rms = float(np.sqrt(np.mean(r[keep] ** 2)))
        keep = np.abs(r) < 2.5 * mad
        if np.count_nonzero(keep) < 3:
            break
    plane = coef[0] + coef[1] * xx + coef[2] * yy
    return plane, rms
