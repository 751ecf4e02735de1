"""Motion depth: the earlier frame warped onto the current one with the road-plane homography, the residual
flow (cv2.DISOpticalFlow) inside the ROI, each pixel triangulated to its height against the road plane fitted
on a ring around the ROI.

The road's own image motion is removed by the warp, so the flow left is the parallax of points off the plane
(about 3 % of the road's motion for 50 mm: docs/mono.md). For a current pixel u with residual flow f the
earlier pixel is m = H(u + f); the point on u's ray at height h projects into the earlier frame at u0(h), and
h is the least-squares solution of u0(0) + J h = m (J = du0/dh along the epipolar line). Everything runs on
the ROI crop only. The earlier frame is chosen by the distance driven since it (services/mono_pipeline/earlier.py).
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from services.mono_pipeline.camera_model import CameraModel
from services.mono_pipeline.depth_source import (
    Box,
    DepthError,
    DepthKind,
    DepthPatch,
    FramePair,
    fit_plane_ring,
    ring_sample,
    robust_plane,
)
from services.mono_pipeline.triangulate import Heights, heights, plane_parallax


def make_flow(preset: str = "medium") -> cv2.DISOpticalFlow:
    presets = {
        "ultrafast": cv2.DISOPTICAL_FLOW_PRESET_ULTRAFAST,
        "fast": cv2.DISOPTICAL_FLOW_PRESET_FAST,
        "medium": cv2.DISOPTICAL_FLOW_PRESET_MEDIUM,
    }
    dis = cv2.DISOpticalFlow.create(presets[preset])
    if preset == "medium":
        dis.setPatchSize(8)
        dis.setPatchStride(3)
        dis.setGradientDescentIterations(25)
        dis.setVariationalRefinementIterations(5)
    return dis


def crop_with_ring(box: Box, width: int, height: int, ring_frac: float, ring_min_px: int, top: int) -> Box:
    """The ROI grown by a ring (for the road-plane fit), clipped to the image and below row ``top``."""
    x0, y0, x1, y1 = box
    m = max(ring_min_px, int(ring_frac * max(x1 - x0, y1 - y0)))
    return (max(0, x0 - m), max(top, y0 - m), min(width, x1 + m), min(height, y1 + m))


def remove_ring_affine(flow: np.ndarray, inner: Box) -> np.ndarray:
    """Subtract the affine flow fitted (robustly) on the ring outside ``inner``: what the body's unknown pitch,
    roll and heave between the frames add to the road's residual motion."""
    h, w = flow.shape[:2]
    ii, jj = ring_sample((h, w), inner, None, 2000)
    out = np.array(flow, dtype=np.float32, copy=True)
    rows = np.arange(h, dtype=np.float32)[:, None]
    cols = np.arange(w, dtype=np.float32)[None, :]
    for c in range(2):
        coef, _ = robust_plane(jj, ii, flow[ii, jj, c], k_mad=3.0)
        out[:, :, c] -= np.float32(coef[0]) + np.float32(coef[1]) * cols + np.float32(coef[2]) * rows
    return out


class MotionDepth:
    """The ``motion`` depth source (metric: metres below the road plane fitted around each ROI)."""

    kind: DepthKind = "metric"
    needs_earlier = True

    def __init__(
        self,
        cam: CameraModel,
        *,
        preset: str = "medium",
        ring_frac: float = 0.35,
        ring_min_px: int = 10,
        max_crop_px: int = 256,
        horizon_margin_px: int = 40,
    ) -> None:
        self.cam = cam
        self.flow = make_flow(preset)
        self.ring_frac = ring_frac
        self.ring_min_px = ring_min_px
        self.max_crop_px = max_crop_px
        horizon = cam.project(cam.centre_v[None, :] + np.array([[1000.0, 0.0, 0.0]]))[0, 1]
        self.top = int(max(0.0, horizon + horizon_margin_px)) if math.isfinite(horizon) else 0

    def residual_heights(
        self,
        pair: FramePair,
        crop: Box,
        scale: float,
        inner_box: Box | None,
        *,
        with_sensitivity: bool = False,
        margin_px: float = 0.0,
    ) -> tuple[Heights, Box, float]:
        """Heights above the road plane over ``crop`` (frame pixels) sampled at ``scale`` cells per pixel: the
        earlier frame warped onto the crop by the road homography, DIS residual flow, its affine part fitted
        outside ``inner_box`` (None: over all of the crop) removed, triangulated in closed form.
        Returns (heights, the inner box in crop cells, pixels per cell)."""
        if pair.earlier is None or pair.motion is None:
            raise DepthError("motion depth needs an earlier frame and the motion since")
        cur, prev = pair.current, pair.earlier
        cx0, cy0, cx1, cy1 = crop
        w_s = max(8, round((cx1 - cx0) * scale))
        h_s = max(8, round((cy1 - cy0) * scale))
        sx, sy = (cx1 - cx0) / w_s, (cy1 - cy0) / h_s
        # crop cell (j, i) -> frame pixel (x0 + (j + 0.5) sx - 0.5, ...)
        cell_to_frame = np.array([[sx, 0, cx0 + 0.5 * sx - 0.5], [0, sy, cy0 + 0.5 * sy - 0.5], [0, 0, 1]])
        pp = plane_parallax(self.cam, pair.motion).on_cells(cell_to_frame)
        cur_c = cur[cy0:cy1, cx0:cx1]
        if (w_s, h_s) != (cx1 - cx0, cy1 - cy0):
            cur_c = cv2.resize(cur_c, (w_s, h_s), interpolation=cv2.INTER_AREA)
        else:
            cur_c = np.ascontiguousarray(cur_c)
        warped = cv2.warpPerspective(
            prev, pp.hm, (w_s, h_s), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_REPLICATE
        )
        flow = np.asarray(self.flow.calc(np.asarray(cur_c, np.uint8), np.asarray(warped, np.uint8), None))  # type: ignore[call-overload]
        if inner_box is None:
            inner = (0, 0, w_s, h_s)
        else:
            bx0, by0, bx1, by1 = inner_box
            inner = (
                max(0, round((bx0 - cx0) / sx)),
                max(0, round((by0 - cy0) / sy)),
                min(w_s, round((bx1 - cx0) / sx)),
                min(h_s, round((by1 - cy0) / sy)),
            )
        flow = remove_ring_affine(flow, inner)
        hs = heights(pp, flow, prev.shape[:2], with_sensitivity=with_sensitivity, margin_px=margin_px)
        if margin_px > 0:  # the current frame's border too (DIS patches leave the image there)
            jj = cx0 + (np.arange(w_s) + 0.5) * sx - 0.5
            ii = cy0 + (np.arange(h_s) + 0.5) * sy - 0.5
            hs.valid &= ((jj >= margin_px) & (jj < cur.shape[1] - margin_px))[None, :]
            hs.valid &= ((ii >= margin_px) & (ii < cur.shape[0] - margin_px))[:, None]
        return hs, inner, sx

    def patch(self, pair: FramePair, box: Box, scale: float | None = None, ring: bool = True) -> DepthPatch:
        """Depth over ``box`` grown by the ring (ring=False: the box itself, the plane fitted on all of it)."""
        if pair.earlier is None or pair.motion is None:
            raise DepthError("motion depth needs an earlier frame and the motion since")
        hgt, wid = pair.current.shape[:2]
        crop = crop_with_ring(box, wid, hgt, self.ring_frac, self.ring_min_px, self.top) if ring else box
        crop = (crop[0], max(crop[1], self.top), crop[2], crop[3])
        cx0, cy0, cx1, cy1 = crop
        if cx1 - cx0 < 8 or cy1 - cy0 < 8:
            raise DepthError(f"ROI {box} is too small or above the road")
        if scale is None:
            scale = min(1.0, self.max_crop_px / max(cx1 - cx0, cy1 - cy0))
        hs, inner, px_per_cell = self.residual_heights(pair, crop, scale, box if ring else None)
        valid = hs.valid
        if np.count_nonzero(valid) < 0.2 * valid.size:
            raise DepthError(f"ROI {box} is not seen in the earlier frame")
        plane, rms = fit_plane_ring(hs.height, valid, inner)
        depth = (plane - hs.height).astype(np.float32)
        depth[~valid] = 0.0
        return DepthPatch(
            depth=depth, valid=valid, box=crop, scale=1.0 / px_per_cell, inner=inner, kind="metric", plane_rms=rms
        )
