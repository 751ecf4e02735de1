"""One ROI through the paper's stages: depth patch -> wireframe -> region -> score, plus metric measures and
the region's place on the road plane. Returns a Measurement (or None when nothing lies below the road)."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from edge.config.schema import MonoConfig
from services.mono_pipeline import wireframe
from services.mono_pipeline.camera_model import CameraModel
from services.mono_pipeline.depth_source import Box, DepthKind, DepthPatch
from services.mono_pipeline.metric import ground_region, measure
from services.mono_pipeline.severity_score import outer_contour, region_mask, severity

MAX_PLAUSIBLE_DEPTH_M = 0.25  # deeper than this is a failed flow, not a pothole
MIN_WIDTH_M = 0.09  # a region narrower than this on the road is a flow spike (the targets are >= 150 mm)


def metric_region(depth: np.ndarray, valid: np.ndarray, level: float, floor_m: float) -> np.ndarray:
    """The pothole region grown on the metric depth map: the connected part, holding the deepest cell of the
    lightly smoothed depth, where the depth exceeds max(level x its robust maximum, floor_m) (the noise floor).
    Smoothing first keeps one spike from being the region's seed; the threshold relative to the robust
    maximum follows the steep rim of a pothole rather than a fixed fraction of a noisy peak."""
    d = np.where(valid, depth, 0.0).astype(np.float32)
    ds = np.asarray(cv2.GaussianBlur(d, (5, 5), 1.0), dtype=np.float32)
    if not valid.any():
        return np.zeros(depth.shape, bool)
    top = float(np.percentile(ds[valid], 99.5))
    if top <= floor_m:
        return np.zeros(depth.shape, bool)
    m = (ds > max(level * top, floor_m)) & valid
    if not m.any():
        return m
    n, labels = cv2.connectedComponents(m.astype(np.uint8), connectivity=8)
    iy, ix = np.unravel_index(int(np.argmax(np.where(m, ds, -1.0))), ds.shape)
    region = np.asarray(labels == labels[iy, ix]) if n > 1 else m
    # fill holes (flow dropouts inside the pothole)
    filled = region.astype(np.uint8)
    contours, _ = cv2.findContours(filled, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    cv2.drawContours(filled, contours, -1, 1, thickness=cv2.FILLED)
    return np.asarray(filled.astype(bool) & valid)


@dataclass
class Measurement:
    """What one frame says about one ROI (vehicle frame of that frame)."""

    stamp_ns: int
    earlier_stamp_ns: int | None
    box: Box
    depth_kind: DepthKind
    position_m: tuple[float, float]
    outline_m: np.ndarray  # (K, 2)
    area_m2: float
    length_m: float
    width_m: float
    score: float
    score_class: str
    irregularity: float
    nodes_px: np.ndarray  # (V, 2) float32 frame pixels
    edges: np.ndarray  # (E, 2) int32
    depth_max_m: float | None = None
    depth_mean_m: float | None = None
    volume_m3: float | None = None
    severity_fhwa: str | None = None
    plane_rms: float = 0.0
    evidence_jpeg: bytes | None = None

    @property
    def quality(self) -> float:
        """Higher is better: near the camera and a clean road-plane fit."""
        x = max(self.position_m[0], 1.0)
        return 1.0 / x / (1.0 + self.plane_rms / 0.004)


def _downscale(patch: DepthPatch, max_px: int) -> DepthPatch:
    h, w = patch.depth.shape
    if max(h, w) <= max_px:
        return patch
    f = max_px / max(h, w)
    size = (max(4, round(w * f)), max(4, round(h * f)))
    d = cv2.resize(patch.depth, size, interpolation=cv2.INTER_AREA)
    v = cv2.resize(patch.valid.astype(np.uint8), size, interpolation=cv2.INTER_NEAREST).astype(bool)
    fx = size[0] / w
    x0, y0, x1, y1 = patch.inner
    inner = (int(x0 * fx), int(y0 * fx), int(np.ceil(x1 * fx)), int(np.ceil(y1 * fx)))
    return DepthPatch(d, v, patch.box, patch.scale * fx, inner, patch.kind, patch.plane_rms)


def evidence(bgr: np.ndarray | None, box: Box, quality: int) -> bytes | None:
    if bgr is None:
        return None
    x0, y0, x1, y1 = box
    ok, buf = cv2.imencode(".jpg", bgr[y0:y1, x0:x1], [cv2.IMWRITE_JPEG_QUALITY, quality])
    return bytes(buf.tobytes()) if ok else None


def analyse(
    patch: DepthPatch,
    cam: CameraModel,
    cfg: MonoConfig,
    stamp_ns: int,
    earlier_stamp_ns: int | None,
    roi: Box,
    bgr: np.ndarray | None = None,
) -> Measurement | None:
    p = _downscale(patch, cfg.max_roi_px)
    metric = p.kind == "metric"
    depth = p.depth
    valid = p.valid & np.isfinite(depth)
    z, _b, wf = wireframe.build(depth, valid, cfg.lambda_sigma, cfg.delta_px, cfg.alpha_deg)
    # the region: the deepest connected part (metric: of the depth below the plane, clipped at 0)
    zr = wireframe.normalise(np.clip(depth, 0.0, None), valid) if metric else z
    inner = np.zeros(depth.shape, bool)
    x0, y0, x1, y1 = p.inner
    inner[y0:y1, x0:x1] = True
    if metric:
        region = metric_region(depth, valid & inner, cfg.region_level, max(cfg.min_depth_m, 3.0 * p.plane_rms))
    else:
        region = region_mask(np.where(inner, zr, 0.0), valid & inner, cfg.region_level)
    if np.count_nonzero(region) < 4:
        return None
    contour = outer_contour(region).astype(np.float64)
    uu, vv = p.pixel_coords()
    cu = p.box[0] + (contour[:, 0] + 0.5) / p.scale - 0.5
    cv_ = p.box[1] + (contour[:, 1] + 0.5) / p.scale - 0.5
    g = ground_region(cam, np.column_stack([cu, cv_]))
    if g is None or g.area_m2 <= 0 or not 0.0 < g.centroid_m[0] < 30.0 or g.width_m < MIN_WIDTH_M:
        return None
    dmax = dmean = vol = None
    fhwa = None
    if metric:
        mm = measure(depth, region, g.area_m2, g.width_m)
        if not cfg.min_depth_m <= mm.depth_max_m <= MAX_PLAUSIBLE_DEPTH_M:
            return None
        dmax, dmean, vol, fhwa = mm.depth_max_m, mm.depth_mean_m, mm.volume_m3, mm.severity_fhwa
    sc = severity(depth, zr, region, cfg, metric=metric, area_m2=g.area_m2)
    nodes = np.column_stack(
        [p.box[0] + (wf.nodes[:, 0] + 0.5) / p.scale - 0.5, p.box[1] + (wf.nodes[:, 1] + 0.5) / p.scale - 0.5]
    ).astype(np.float32)
    del uu, vv
    return Measurement(
        stamp_ns=stamp_ns,
        earlier_stamp_ns=earlier_stamp_ns,
        box=roi,
        depth_kind=p.kind,
        position_m=g.centroid_m,
        outline_m=g.outline_m,
        area_m2=g.area_m2,
        length_m=g.length_m,
        width_m=g.width_m,
        score=sc.score,
        score_class=sc.klass,
        irregularity=sc.irregularity,
        nodes_px=nodes,
        edges=wf.edges,
        depth_max_m=dmax,
        depth_mean_m=dmean,
        volume_m3=vol,
        severity_fhwa=fhwa,
        plane_rms=p.plane_rms,
        evidence_jpeg=evidence(bgr, roi, cfg.evidence_jpeg_quality),
    )
