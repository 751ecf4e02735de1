"""Coordinate frames: the one definition of extrinsics, shared by the simulator, fusion, mono and tracker.

Vehicle frame: x forward, y left, z up, origin on the ground under the rear axle. A sensor's extrinsic
(``xyz_m``, ``rpy_deg``) maps sensor coordinates into the vehicle frame: p_vehicle = R p_sensor + t with
R = Rz(yaw) Ry(pitch) Rx(roll). With y to the left, a positive pitch turns the x axis down (nose down).
A camera's body frame is the same (x along the optical axis, y left, z up); OpenCV's optical frame is
x right, y down, z forward: p_optical = OPTICAL_FROM_BODY p_body.
"""

from __future__ import annotations

import math

import numpy as np

from edge.config.schema import Extrinsic, Intrinsics

OPTICAL_FROM_BODY = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])


def rpy_matrix(roll: np.ndarray | float, pitch: np.ndarray | float, yaw: np.ndarray | float) -> np.ndarray:
    """R = Rz(yaw) Ry(pitch) Rx(roll), radians; broadcasts over arrays (shape (..., 3, 3))."""
    r, p, y = (np.asarray(a, dtype=np.float64) for a in (roll, pitch, yaw))
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    m = np.empty((*np.broadcast(r, p, y).shape, 3, 3))
    m[..., 0, 0] = cy * cp
    m[..., 0, 1] = cy * sp * sr - sy * cr
    m[..., 0, 2] = cy * sp * cr + sy * sr
    m[..., 1, 0] = sy * cp
    m[..., 1, 1] = sy * sp * sr + cy * cr
    m[..., 1, 2] = sy * sp * cr - cy * sr
    m[..., 2, 0] = -sp
    m[..., 2, 1] = cp * sr
    m[..., 2, 2] = cp * cr
    return m


def rpy_from_matrix(m: np.ndarray) -> tuple[float, float, float]:
    """(roll, pitch, yaw) in radians of a rotation matrix built by :func:`rpy_matrix`."""
    pitch = -math.asin(max(-1.0, min(1.0, float(m[2, 0]))))
    roll = math.atan2(float(m[2, 1]), float(m[2, 2]))
    yaw = math.atan2(float(m[1, 0]), float(m[0, 0]))
    return roll, pitch, yaw


def extrinsic_rt(ext: Extrinsic) -> tuple[np.ndarray, np.ndarray]:
    """(R, t): sensor -> vehicle."""
    r = rpy_matrix(*(math.radians(a) for a in ext.rpy_deg))
    return r, np.asarray(ext.xyz_m, dtype=np.float64)


def sensor_to_vehicle(ext: Extrinsic) -> np.ndarray:
    """The 4x4 homogeneous transform sensor -> vehicle."""
    r, t = extrinsic_rt(ext)
    m = np.eye(4)
    m[:3, :3] = r
    m[:3, 3] = t
    return m


def vehicle_to_optical(ext: Extrinsic) -> np.ndarray:
    """The 4x4 transform vehicle -> camera optical frame (what cv2.projectPoints' rvec/tvec express)."""
    r, t = extrinsic_rt(ext)
    m = np.eye(4)
    m[:3, :3] = OPTICAL_FROM_BODY @ r.T
    m[:3, 3] = -(OPTICAL_FROM_BODY @ r.T @ t)
    return m


def camera_matrix(k: Intrinsics) -> np.ndarray:
    return np.array([[k.fx, 0.0, k.cx], [0.0, k.fy, k.cy], [0.0, 0.0, 1.0]])


def dist_coeffs(k: Intrinsics) -> np.ndarray:
    return np.asarray(k.dist, dtype=np.float64)
