"""Metric measures of a region when depth is metric: depth in mm, outline, area and position on the road plane
(the ground-plane homography of the camera), length and width, volume, FHWA severity (edge/severity.py)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from edge.geometry.shape import min_area_rect_points, polygon_area
from edge.severity import fhwa_severity
from services.mono_pipeline.camera_model import CameraModel


@dataclass(frozen=True)
class GroundRegion:
    """A region on the road plane, in the vehicle frame."""

    outline_m: np.ndarray  # (K, 2) x, y
    centroid_m: tuple[float, float]
    area_m2: float
    length_m: float
    width_m: float


@dataclass(frozen=True)
class MetricMeasure:
    depth_max_m: float
    depth_mean_m: float
    volume_m3: float
    severity_fhwa: str | None


def ground_region(cam: CameraModel, contour_uv: np.ndarray) -> GroundRegion | None:
    """The region whose image outline is contour_uv (K, 2) frame pixels, on the road plane z = 0."""
    if contour_uv.shape[0] < 3:
        return None
    g = cam.ground(contour_uv[:, 0], contour_uv[:, 1], 0.0)
    ok = np.all(np.isfinite(g), axis=1)
    if np.count_nonzero(ok) < 3:
        return None
    xy = g[ok, :2]
    area = polygon_area(xy)
    x, y = xy[:, 0], xy[:, 1]
    a2 = np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))
    if abs(a2) > 1e-12:
        cx = float(np.sum((x + np.roll(x, -1)) * (x * np.roll(y, -1) - np.roll(x, -1) * y)) / (3 * a2))
        cy = float(np.sum((y + np.roll(y, -1)) * (x * np.roll(y, -1) - np.roll(x, -1) * y)) / (3 * a2))
    else:
        cx, cy = float(x.mean()), float(y.mean())
    rect = min_area_rect_points(xy)
    return GroundRegion(xy.astype(np.float32), (cx, cy), float(area), rect.length, rect.width)


def measure(depth_m: np.ndarray, region: np.ndarray, area_m2: float, width_m: float) -> MetricMeasure:
    """Depth statistics of the region (robust maximum: the 98th percentile) and FHWA severity."""
    vals = depth_m[region].astype(np.float64)
    if vals.size == 0:
        return MetricMeasure(0.0, 0.0, 0.0, None)
    dmax = max(0.0, float(np.percentile(vals, 98)))
    dmean = max(0.0, float(vals.mean()))
    return MetricMeasure(dmax, dmean, dmean * area_m2, fhwa_severity(dmax, width_m))
