"""One sweep into the vehicle frame at one reference time: crop to the road early, then per-point time deskew.

A LidarScan holds points in the sensor frame, each with its time after the scan's stamp. At 50 mph the
vehicle moves 2.2 m during one rotation, so every point is placed with the odometry pose at its own time
(binned to ``TIME_BINS`` poses per sweep: 0.8 ms, at most 9 mm off at 50 mph), then expressed in the vehicle
frame at the reference time (the newest point's time).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from services.fusion_pipeline.egomotion import Odometry

TIME_BINS = 128


@dataclass(frozen=True)
class Crop:
    """The road region kept from each sweep (vehicle frame, metres)."""

    x_min_m: float = 1.5
    x_max_m: float = 30.0
    half_width_m: float = 5.0
    z_max_m: float = 0.5  # |z| of the static-extrinsic vehicle frame: the road and what lies on it


@dataclass
class DeskewedSweep:
    xyz: np.ndarray  # (N, 3) float64 vehicle frame at t_ref_ns
    t_ref_ns: int
    pose_ref: tuple[float, float, float]  # odometry pose at t_ref_ns
    n_raw: int
    n_kept: int
    keep: np.ndarray | None = None  # (n_raw,) bool: which of the sweep's points these are (their other fields)


def to_vehicle(xyz_sensor: np.ndarray, r: np.ndarray, t: np.ndarray) -> np.ndarray:
    """p_vehicle = R p_sensor + t (float32 in, float32 out)."""
    p = xyz_sensor @ r.T.astype(np.float32)
    for k, tk in enumerate(t.astype(np.float32)):  # a column at a time: broadcasting (3,) over rows is 5x slower
        p[:, k] += tk
    return p


def crop_mask(p: np.ndarray, crop: Crop) -> np.ndarray:
    x, y, z = p[:, 0], p[:, 1], p[:, 2]
    return (x >= crop.x_min_m) & (x <= crop.x_max_m) & (np.abs(y) <= crop.half_width_m) & (np.abs(z) <= crop.z_max_m)


def deskew(
    xyz_sensor: np.ndarray,
    t_offset_s: np.ndarray,
    stamp_ns: int,
    r: np.ndarray,
    t: np.ndarray,
    odo: Odometry,
    crop: Crop,
) -> DeskewedSweep:
    """Cropped points of one sweep in the vehicle frame at the newest point's time."""
    n_raw = int(xyz_sensor.shape[0])
    p = to_vehicle(np.asarray(xyz_sensor, dtype=np.float32), r, t)
    keep = crop_mask(p, crop) & np.isfinite(t_offset_s)
    p = np.take(p, np.flatnonzero(keep), axis=0).astype(np.float64)  # rows by index: 3x a boolean row mask
    toff = np.asarray(t_offset_s)[keep].astype(np.float64)  # the kept points alone converted
    span = float(toff.max()) if toff.size else 0.0
    t_ref = stamp_ns + round(span * 1e9)
    ref = odo.pose_at(t_ref)
    pose_ref = (float(ref[0][0]), float(ref[1][0]), float(ref[2][0]))
    if toff.size == 0:
        return DeskewedSweep(np.zeros((0, 3)), t_ref, pose_ref, n_raw, 0, keep)
    b = np.minimum((toff / max(span, 1e-9) * TIME_BINS).astype(np.int64), TIME_BINS - 1)
    tb = stamp_ns + np.round((np.arange(TIME_BINS) + 0.5) / TIME_BINS * span * 1e9).astype(np.int64)
    bx, by, byaw = odo.pose_at(tb)
    # relative pose of each bin in the reference vehicle frame
    c0, s0 = np.cos(pose_ref[2]), np.sin(pose_ref[2])
    dx, dy = bx - pose_ref[0], by - pose_ref[1]
    rx, ry, ryaw = c0 * dx + s0 * dy, -s0 * dx + c0 * dy, byaw - pose_ref[2]
    c, s = np.cos(ryaw)[b], np.sin(ryaw)[b]
    x, y = p[:, 0], p[:, 1]
    out = np.empty_like(p)
    out[:, 0] = rx[b] + c * x - s * y
    out[:, 1] = ry[b] + s * x + c * y
    out[:, 2] = p[:, 2]
    return DeskewedSweep(out, t_ref, pose_ref, n_raw, int(out.shape[0]), keep)
