"""ROIs: the detector's boxes when it runs, else candidates from motion depth on the near road band (regions
that sit below the road plane)."""

from __future__ import annotations

import cv2
import numpy as np

from services.mono_pipeline.camera_model import CameraModel
from services.mono_pipeline.depth_source import Box, DepthPatch


def clip_box(box: tuple[float, float, float, float], width: int, height: int) -> Box | None:
    x0, y0, x1, y1 = (int(np.floor(box[0])), int(np.floor(box[1])), int(np.ceil(box[2])), int(np.ceil(box[3])))
    x0, y0, x1, y1 = max(0, x0), max(0, y0), min(width, x1), min(height, y1)
    if x1 - x0 < 4 or y1 - y0 < 4:
        return None
    return (x0, y0, x1, y1)


def boxes_from_detector(boxes: np.ndarray, width: int, height: int, max_rois: int) -> list[Box]:
    """Detector boxes (K, 4) x1 y1 x2 y2 clipped to the frame; degenerate ones dropped."""
    out = []
    for b in np.asarray(boxes, dtype=np.float64).reshape(-1, 4)[:max_rois]:
        if not np.all(np.isfinite(b)):
            continue
        c = clip_box((b[0], b[1], b[2], b[3]), width, height)
        if c is not None:
            out.append(c)
    return out


def road_band(cam: CameraModel, near_m: float, far_m: float, half_width_m: float) -> Box | None:
    """The image box of the road from near_m to far_m ahead, +-half_width_m across."""
    pts = np.array([[x, y, 0.0] for x in (near_m, far_m) for y in (-half_width_m, half_width_m)])
    uv = cam.project(pts)
    if not np.all(np.isfinite(uv)):
        return None
    return clip_box((uv[:, 0].min(), uv[:, 1].min(), uv[:, 0].max(), uv[:, 1].max()), cam.width, cam.height)


def candidates(patch: DepthPatch, cam: CameraModel, min_depth_m: float, min_size_m: float,
               max_rois: int) -> list[Box]:  # fmt: skip
    """Boxes (frame pixels) around the connected parts of the band that lie min_depth_m below the road."""
    d = np.where(patch.valid, patch.depth, 0.0).astype(np.float32)
    d = np.asarray(cv2.GaussianBlur(d, (5, 5), 1.0), dtype=np.float32)
    mask = (d > min_depth_m).astype(np.uint8)
    mask = np.asarray(cv2.morphologyEx(mask, cv2.MORPH_OPEN, np.ones((3, 3), np.uint8)), dtype=np.uint8)
    n, labels, st, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    found: list[tuple[float, Box]] = []
    uu, vv = patch.pixel_coords()
    for i in range(1, n):
        x, y, w, h, _area = (int(a) for a in st[i])
        if w < 2 or h < 2:
            continue
        u0, v0 = float(uu[y, x]) - 0.5 / patch.scale, float(vv[y, x]) - 0.5 / patch.scale
        u1 = float(uu[y + h - 1, x + w - 1]) + 0.5 / patch.scale
        v1 = float(vv[y + h - 1, x + w - 1]) + 0.5 / patch.scale
        g = cam.ground(np.array([u0, u1, u0]), np.array([v1, v1, v0]), 0.0)
        if not np.all(np.isfinite(g)):
            continue
        across = abs(g[1, 1] - g[0, 1])
        along = abs(g[2, 0] - g[0, 0])
        if min(across, along) < min_size_m:
            continue
        pad_u, pad_v = 0.3 * (u1 - u0), 0.3 * (v1 - v0)
        b = clip_box((u0 - pad_u, v0 - pad_v, u1 + pad_u, v1 + pad_v), cam.width, cam.height)
        if b is not None:
            found.append((float(d[labels == i].max()), b))
    found.sort(key=lambda t: -t[0])
    return [b for _, b in found[:max_rois]]
