"""The pinhole camera on the vehicle: pixel rays, where they meet the road plane, projection.

Vehicle frame (x forward, y left, z up, origin on the ground under the rear axle) and the extrinsic
convention of edge/transforms.py. Lens distortion is not modelled here: frames are taken as undistorted.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from edge.config.schema import CameraConfig
from edge.transforms import camera_matrix, vehicle_to_optical


@dataclass(frozen=True)
class CameraModel:
    k: np.ndarray  # 3x3
    rot: np.ndarray  # 3x3 vehicle -> optical
    trans: np.ndarray  # (3,) vehicle -> optical
    width: int
    height: int

    @classmethod
    def from_config(cls, cfg: CameraConfig) -> CameraModel:
        m = vehicle_to_optical(cfg.extrinsic)
        return cls(camera_matrix(cfg.intrinsics), m[:3, :3], m[:3, 3], cfg.width, cfg.height)

    @property
    def centre_v(self) -> np.ndarray:
        """The camera centre in the vehicle frame."""
        return np.asarray(-self.rot.T @ self.trans)

    def rays_v(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """(N, 3) ray directions in the vehicle frame (not normalised) of pixels (u, v)."""
        kinv = np.linalg.inv(self.k)
        pix = np.stack([np.ravel(u), np.ravel(v), np.ones(np.size(u))], axis=0)
        return np.asarray((self.rot.T @ (kinv @ pix)).T)

    def ground(self, u: np.ndarray, v: np.ndarray, h: np.ndarray | float = 0.0) -> np.ndarray:
        """(N, 3) points where the rays of pixels (u, v) meet the plane z = h (NaN where they do not)."""
        d = self.rays_v(u, v)
        c = self.centre_v
        with np.errstate(divide="ignore", invalid="ignore"):
            s = (np.ravel(np.broadcast_to(h, np.shape(u))) - c[2]) / d[:, 2]
        s = np.where(s > 0, s, np.nan)
        return c[None, :] + s[:, None] * d

    def project(self, p_v: np.ndarray) -> np.ndarray:
        """(N, 2) pixels of vehicle-frame points (N, 3) (NaN behind the camera)."""
        po = p_v @ self.rot.T + self.trans
        z = np.where(po[:, 2] > 1e-6, po[:, 2], np.nan)
        uv = po @ self.k.T
        return np.stack([uv[:, 0] / z, uv[:, 1] / z], axis=1)

    def row_of_distance(self, x_m: float) -> float:
        """The image row where the road straight ahead is x_m ahead of the rear axle (clipped to the image)."""
        uv = self.project(np.array([[x_m, 0.0, 0.0]]))[0]
        return float(np.clip(uv[1], 0, self.height - 1)) if np.isfinite(uv[1]) else 0.0
