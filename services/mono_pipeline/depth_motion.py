"""Motion depth: the earlier frame warped onto the current one with the road-plane homography, the residual
flow (cv2.DISOpticalFlow) inside the ROI, each pixel triangulated to its height against the road plane fitted
on a ring around the ROI.

The road's own image motion is removed by the warp, so the flow left is the parallax of points off the plane
(about 3 % of the road's motion for 50 mm: docs/mono.md). For a current pixel u with residual flow f the
earlier pixel is m = H(u + f); the point on u's ray at height h projects into the earlier frame at u0(h), and
h is the least-squares solution of u0(0) + J h = m (J = du0/dh along the epipolar line). Everything runs on
the ROI crop only. The frame gap is chosen from the speed: the baseline (distance driven between the two
frames) targets ``baseline_m`` within [1, max_gap] frames.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from services.mono_pipeline.camera_model import CameraModel
from services.mono_pipeline.depth_source import Box, DepthError, DepthKind, DepthPatch, FramePair, fit_plane_ring
from services.mono_pipeline.motion import HomographyError, apply_h, road_homography

H_EPS_M = 0.01


def frame_gap(speed_mps: float, fps: float, baseline_m: float, max_gap: int) -> int:
    """Frames between the earlier and the current frame for a baseline of about baseline_m at this speed."""
    if speed_mps <= 0.1:
        return max_gap
    return int(min(max_gap, max(1, round(baseline_m * fps / speed_mps))))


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
    ring = np.ones((h, w), bool)
    x0, y0, x1, y1 = inner
    ring[y0:y1, x0:x1] = False
    if np.count_nonzero(ring) < 12:
        ring[:] = True
    yy, xx = np.mgrid[0:h, 0:w]
    step = max(1, int(math.sqrt(np.count_nonzero(ring) / 2000)))
    sel = ring[::step, ::step].ravel()
    a_all = np.column_stack([np.ones(xx.size), xx.ravel() / w, yy.ravel() / h])
    a = np.column_stack([np.ones(sel.size), (xx[::step, ::step].ravel() / w), (yy[::step, ::step].ravel() / h)])[sel]
    out = flow.astype(np.float64)
    for c in range(2):
        z = flow[::step, ::step, c].ravel()[sel].astype(np.float64)
        keep = np.ones(z.size, bool)
        coef = np.zeros(3)
        for _ in range(3):
            coef, *_ = np.linalg.lstsq(a[keep], z[keep], rcond=None)
            r = z - a @ coef
            mad = float(np.median(np.abs(r[keep]))) * 1.4826 + 1e-6
            keep = np.abs(r) < 3.0 * mad
            if np.count_nonzero(keep) < 6:
                break
        out[:, :, c] -= (a_all @ coef).reshape(h, w)
    return out.astype(np.float32)


class MotionDepth:
    """The ``motion`` depth source (metric: metres below the road plane fitted around each ROI)."""

    kind: DepthKind = "metric"
    needs_earlier = True

    def __init__(self, cam: CameraModel, *, preset: str = "medium", ring_frac: float = 0.35,
                 ring_min_px: int = 10, max_crop_px: int = 256, horizon_margin_px: int = 40) -> None:  # fmt: skip
        self.cam = cam
        self.flow = make_flow(preset)
        self.ring_frac = ring_frac
        self.ring_min_px = ring_min_px
        self.max_crop_px = max_crop_px
        horizon = cam.project(cam.centre_v[None, :] + np.array([[1000.0, 0.0, 0.0]]))[0, 1]
        self.top = int(max(0.0, horizon + horizon_margin_px)) if math.isfinite(horizon) else 0

    def patch(self, pair: FramePair, box: Box, scale: float | None = None, ring: bool = True) -> DepthPatch:
        """Depth over ``box`` grown by the ring (ring=False: the box itself, the plane fitted on all of it)."""
        if pair.earlier is None or pair.motion is None:
            raise DepthError("motion depth needs an earlier frame and the motion since")
        cur, prev, motion = pair.current, pair.earlier, pair.motion
        hgt, wid = cur.shape[:2]
        crop = crop_with_ring(box, wid, hgt, self.ring_frac, self.ring_min_px, self.top) if ring else box
        cx0, cy0, cx1, cy1 = crop
        if cx1 - cx0 < 8 or cy1 - cy0 < 8:
            raise DepthError(f"ROI {box} is too small or above the road")
        if scale is None:
            scale = min(1.0, self.max_crop_px / max(cx1 - cx0, cy1 - cy0))
        try:
            hom = road_homography(self.cam, motion, crop)
        except HomographyError as exc:
            raise DepthError(str(exc)) from None
        w_s = max(8, round((cx1 - cx0) * scale))
        h_s = max(8, round((cy1 - cy0) * scale))
        sx, sy = (cx1 - cx0) / w_s, (cy1 - cy0) / h_s
        # crop cell (j, i) -> frame pixel (x0 + (j + 0.5) sx - 0.5, ...)
        cell_to_frame = np.array([[sx, 0, cx0 + 0.5 * sx - 0.5], [0, sy, cy0 + 0.5 * sy - 0.5], [0, 0, 1]])
        m_warp = hom @ cell_to_frame
        cur_c = cur[cy0:cy1, cx0:cx1]
        if scale < 1.0:
            cur_c = cv2.resize(cur_c, (w_s, h_s), interpolation=cv2.INTER_AREA)
        else:
            cur_c = np.ascontiguousarray(cur_c)
        warped = cv2.warpPerspective(prev, m_warp, (w_s, h_s), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                                     borderMode=cv2.BORDER_REPLICATE)  # fmt: skip
        flow = np.asarray(self.flow.calc(np.asarray(cur_c, np.uint8), np.asarray(warped, np.uint8), None))  # type: ignore[call-overload]
        ix0 = round((box[0] - cx0) / sx)
        iy0 = round((box[1] - cy0) / sy)
        ix1 = round((box[2] - cx0) / sx)
        iy1 = round((box[3] - cy0) / sy)
        inner = (max(0, ix0), max(0, iy0), min(w_s, ix1), min(h_s, iy1))
        flow = remove_ring_affine(flow, inner)
        jj, ii = np.meshgrid(np.arange(w_s, dtype=np.float64), np.arange(h_s, dtype=np.float64))
        cells = np.column_stack([jj.ravel(), ii.ravel()])
        earlier_0 = apply_h(m_warp, cells)
        matched = apply_h(m_warp, cells + flow.reshape(-1, 2).astype(np.float64))
        frame_uv = apply_h(cell_to_frame, cells)
        g0 = self.cam.ground(frame_uv[:, 0], frame_uv[:, 1], 0.0)
        ge = self.cam.ground(frame_uv[:, 0], frame_uv[:, 1], H_EPS_M)
        u_e = self.cam.project(motion.to_earlier(ge))
        u_0 = self.cam.project(motion.to_earlier(g0))
        jac = (u_e - u_0) / H_EPS_M
        r = matched - earlier_0
        jn = np.einsum("ij,ij->i", jac, jac)
        with np.errstate(divide="ignore", invalid="ignore"):
            height = np.einsum("ij,ij->i", jac, r) / jn
        inside = ((earlier_0[:, 0] >= 0) & (earlier_0[:, 0] < wid - 1) & (earlier_0[:, 1] >= 0)
                  & (earlier_0[:, 1] < hgt - 1) & np.isfinite(height) & (jn > 1e-6))  # fmt: skip
        height = np.where(inside, height, 0.0).reshape(h_s, w_s)
        valid = inside.reshape(h_s, w_s)
        plane, rms = fit_plane_ring(height, valid, inner)
        depth = (plane - height).astype(np.float32)
        depth[~valid] = 0.0
        return DepthPatch(depth=depth, valid=valid, box=crop, scale=1.0 / sx, inner=inner, kind="metric",
                          plane_rms=rms)  # fmt: skip
