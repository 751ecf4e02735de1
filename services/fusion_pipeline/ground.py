"""Re-registering each sweep to the ground: the road plane near the vehicle, fitted every sweep.

The body pitches, rolls and heaves on its suspension, so the static extrinsic leaves the road tilted and offset
by a few tenths of a degree and centimetres, which at 20 m is centimetres of height. Each sweep's points near
the vehicle (``x`` in [x_min, x_max], ``|y|`` <= half_width) get a robust plane z = a x + b y + c (least squares,
then refits on the points within max(3 sigma, floor) of it); the sweep's heights are then taken from that plane.
The same fit, in the sensor frame and averaged over many sweeps, gives the LiDAR's mount (height, pitch, roll)
for `pothole calibrate lidar-ground`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from services.fusion_pipeline.robust import median


@dataclass(frozen=True)
class GroundRegion:
    x_min_m: float = 3.0
    x_max_m: float = 16.0
    half_width_m: float = 3.0
    band_m: float = 0.15  # initial band around z = 0 (the static extrinsic's road)
    refits: int = 3
    floor_m: float = 0.01  # refit inlier band never narrower than this
    min_points: int = 200


@dataclass
class GroundFit:
    a: float  # dz/dx
    b: float  # dz/dy
    c: float  # z at the vehicle origin
    sigma_m: float
    n_inliers: int

    @property
    def pitch_rad(self) -> float:
        """Nose-down pitch of the body relative to the road (positive: the road seems to rise ahead)."""
        return math.atan(self.a)

    @property
    def roll_rad(self) -> float:
        return -math.atan(self.b)

    def height(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        return self.a * x + self.b * y + self.c


class GroundError(ValueError):
    """Too few road points near the vehicle to fit the ground (names how many)."""


def fit_ground(xyz: np.ndarray, region: GroundRegion | None = None, *, stride: int = 1) -> GroundFit:
    """The road plane of one sweep (vehicle frame); raises GroundError when the region holds too few points."""
    g = region or GroundRegion()
    x, y, z = xyz[::stride, 0], xyz[::stride, 1], xyz[::stride, 2]
    sel = (x >= g.x_min_m) & (x <= g.x_max_m) & (np.abs(y) <= g.half_width_m) & (np.abs(z) <= g.band_m)
    if np.count_nonzero(sel) < g.min_points:
        raise GroundError(f"{int(np.count_nonzero(sel))} road points near the vehicle (need {g.min_points})")
    xs, ys, zs = x[sel], y[sel], z[sel]
    a_mat = np.column_stack([xs, ys, np.ones_like(xs)])
    inl = np.ones(xs.size, dtype=bool)
    coef = np.zeros(3)
    sigma = g.band_m
    for _ in range(g.refits + 1):
        if np.count_nonzero(inl) < 3:
            break
        rows = np.flatnonzero(inl)  # rows by index: 3x a boolean row mask on (N, 3)
        coef, *_ = np.linalg.lstsq(np.take(a_mat, rows, axis=0), zs[rows], rcond=None)
        r = zs - a_mat @ coef
        sigma = 1.4826 * median(np.abs(r[inl]))
        inl = np.abs(r) <= max(3.0 * sigma, g.floor_m)
    return GroundFit(float(coef[0]), float(coef[1]), float(coef[2]), sigma, int(np.count_nonzero(inl)))


@dataclass
class MountEstimate:
    """The LiDAR's mount from flat road: height above it, pitch (nose down positive) and roll, degrees."""

    height_m: float
    pitch_deg: float
    roll_deg: float
    sigma_m: float
    sweeps: int


def mount_from_sensor_points(xyz_sensor: list[np.ndarray], region: GroundRegion | None = None) -> MountEstimate:
    """Fit the road plane in the SENSOR frame over several sweeps: n . p + d = 0 -> height, pitch and roll.

    The sensor frame of a level LiDAR is x forward, y left, z up; the road's normal in it, n = R^T e_z =
    (-sin p, cos p sin r, cos p cos r) for R = Ry(p) Rx(r), gives pitch = -asin(n_x) (nose down positive) and
    roll = atan2(n_y, n_z); the height is
    the distance from the sensor origin to the plane. Points are taken below the sensor (the road) within
    the region's range, by a robust refit like :func:`fit_ground`.
    """
    g = region or GroundRegion()
    pts = []
    for p in xyz_sensor:
        rng = np.hypot(p[:, 0], p[:, 1])
        sel = (rng >= g.x_min_m) & (rng <= g.x_max_m) & (p[:, 2] < -0.5) & (np.abs(p[:, 1]) <= g.half_width_m)
        pts.append(p[sel].astype(np.float64))
    if not pts or sum(len(p) for p in pts) < g.min_points:
        raise GroundError("too few road points below the sensor to fit the ground")
    q = np.concatenate(pts)
    a_mat = np.column_stack([q[:, 0], q[:, 1], np.ones(len(q))])
    inl = np.ones(len(q), dtype=bool)
    coef = np.zeros(3)
    sigma = 1.0
    for _ in range(6):
        coef, *_ = np.linalg.lstsq(a_mat[inl], q[inl, 2], rcond=None)
        r = q[:, 2] - a_mat @ coef
        sigma = 1.4826 * float(np.median(np.abs(r[inl])))
        inl = np.abs(r) <= max(3.0 * sigma, 0.01)
    # plane z = a x + b y + c  ->  normal (-a, -b, 1) / norm, up
    n = np.array([-coef[0], -coef[1], 1.0])
    n /= np.linalg.norm(n)
    height = abs(coef[2]) / math.sqrt(coef[0] ** 2 + coef[1] ** 2 + 1.0)
    pitch = -math.asin(max(-1.0, min(1.0, float(n[0]))))
    roll = math.atan2(float(n[1]), float(n[2]))
    return MountEstimate(height, math.degrees(pitch), math.degrees(roll), sigma, len(xyz_sensor))
