"""ROIs: the detector's boxes when it runs, else candidates from motion depth on the near road band (regions
that sit below the road plane: services/mono_pipeline/band.py)."""

from __future__ import annotations

import numpy as np

from services.mono_pipeline.camera_model import CameraModel
from services.mono_pipeline.depth_source import Box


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


def merge_boxes(boxes: list[Box], max_rois: int, min_iou: float = 0.5) -> list[Box]:
    """The boxes in order, without those that overlap an earlier one with an intersection over union above
    ``min_iou`` (a track's predicted box and the band's candidate for the same pothole; neighbours of a
    cluster overlap less and keep their own ROIs: one ROI measures one pothole)."""
    out: list[Box] = []
    for b in boxes:
        area_b = (b[2] - b[0]) * (b[3] - b[1])
        dup = False
        for a in out:
            iw = min(a[2], b[2]) - max(a[0], b[0])
            ih = min(a[3], b[3]) - max(a[1], b[1])
            inter = iw * ih if iw > 0 and ih > 0 else 0
            if inter > min_iou * (area_b + (a[2] - a[0]) * (a[3] - a[1]) - inter):
                dup = True
                break
        if not dup:
            out.append(b)
        if len(out) >= max_rois:
            break
    return out
