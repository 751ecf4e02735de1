"""The vehicle's planar motion between two frames from speed and yaw rate, and the road-plane homography.

Motion: the current vehicle frame expressed in the earlier one, p_earlier = Rz(dyaw) p_current + (dx, dy, 0),
from a constant speed and yaw rate over the frame gap (a circular arc). The road plane z = 0 maps current
pixels to earlier pixels by a homography: warp the earlier frame with it and the road lines up; what still
moves is the parallax of points off the plane.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from services.mono_pipeline.camera_model import CameraModel


@dataclass(frozen=True)
class PlanarMotion:
    dx: float
    dy: float
    dyaw: float

    @classmethod
    def from_speed(cls, speed_mps: float, yaw_rate_rps: float, dt_s: float) -> PlanarMotion:
        dpsi = yaw_rate_rps * dt_s
        dist = speed_mps * dt_s
        if abs(dpsi) < 1e-6:
            return cls(dist, dist * dpsi / 2, dpsi)
        r = dist / dpsi
        return cls(r * math.sin(dpsi), r * (1 - math.cos(dpsi)), dpsi)

    @property
    def distance(self) -> float:
        return math.hypot(self.dx, self.dy)

    def to_earlier(self, p: np.ndarray) -> np.ndarray:
        """Current vehicle-frame points (N, 3) in the earlier vehicle frame."""
        c, s = math.cos(self.dyaw), math.sin(self.dyaw)
        out = np.empty_like(p)
        out[:, 0] = c * p[:, 0] - s * p[:, 1] + self.dx
        out[:, 1] = s * p[:, 0] + c * p[:, 1] + self.dy
        out[:, 2] = p[:, 2]
        return out

    def to_current(self, p: np.ndarray) -> np.ndarray:
        """Earlier vehicle-frame points (N, 3) in the current vehicle frame."""
        c, s = math.cos(self.dyaw), math.sin(self.dyaw)
        q = p.copy()
        q[:, 0] -= self.dx
        q[:, 1] -= self.dy
        out = np.empty_like(p)
        out[:, 0] = c * q[:, 0] + s * q[:, 1]
        out[:, 1] = -s * q[:, 0] + c * q[:, 1]
        out[:, 2] = q[:, 2]
        return out


class HomographyError(ValueError):
    """The road plane cannot be mapped between the two frames here (it is not seen in both)."""


def road_homography(cam: CameraModel, motion: PlanarMotion, box: tuple[int, int, int, int]) -> np.ndarray:
    """H (3x3) taking current-frame pixels inside box (x0, y0, x1, y1) to earlier-frame pixels, plane z = 0."""
    x0, y0, x1, y1 = box
    u = np.array([x0, x1, x1, x0], dtype=np.float64)
    v = np.array([y0, y0, y1, y1], dtype=np.float64)
    g = cam.ground(u, v, 0.0)
    if not np.all(np.isfinite(g)):
        raise HomographyError(f"box {box} reaches above the horizon")
    uv0 = cam.project(motion.to_earlier(g))
    if not np.all(np.isfinite(uv0)):
        raise HomographyError(f"box {box} is behind the earlier camera")
    src = np.stack([u, v], axis=1).astype(np.float32)
    return np.asarray(cv2.getPerspectiveTransform(src, uv0.astype(np.float32)), dtype=np.float64)


def apply_h(h: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Pixels (N, 2) through a homography."""
    p = np.column_stack([uv, np.ones(uv.shape[0])]) @ h.T
    return p[:, :2] / p[:, 2:3]
