"""A straight drive north for the tracker tests: fixes, speed and observations of potholes at known ENU."""

from __future__ import annotations

import numpy as np

from edge.messages import Array, GnssFix, Observation, VehicleSpeed
from services.tracking.geodesy import LocalFrame

LAT0, LON0 = 52.0, 13.0
FRAME = LocalFrame(LAT0, LON0)
ANTENNA_X = 1.0  # the sim vehicle's antenna: 1 m ahead of the rear axle


def fix(t_ns: int, north_m: float, speed: float, seq: int = 0) -> GnssFix:
    lat, lon, _ = FRAME.to_wgs84(0.0, north_m + ANTENNA_X)
    return GnssFix(
        stamp_ns=t_ns,
        recv_mono_ns=0,
        seq=seq,
        source="test",
        clock="gnss",
        utc_ns=t_ns,
        valid=True,
        mode=3,
        quality="gps",
        lat_deg=lat,
        lon_deg=lon,
        speed_mps=speed,
        course_deg=0.0,
        h_acc_m=0.5,
    )


def speed(t_ns: int, v: float, yaw: float = 0.0, seq: int = 0) -> VehicleSpeed:
    return VehicleSpeed(stamp_ns=t_ns, recv_mono_ns=0, seq=seq, source="test", speed_mps=v, yaw_rate_rps=yaw)


def observation(
    t_ns: int,
    vehicle_north_m: float,
    pothole_en: tuple[float, float],
    *,
    track_id: int = 1,
    pipeline: str = "fusion",
    status: str = "provisional",
    depth: float = 0.04,
    radius: float = 0.2,
    sigma: float = 0.05,
    confidence: float = 0.9,
    seq: int = 0,
) -> Observation:
    e, n = pothole_en
    x, y = n - vehicle_north_m, -e
    ang = np.linspace(0, 2 * np.pi, 12, endpoint=False)
    outline = np.stack([x + radius * np.cos(ang), y + radius * np.sin(ang)], axis=1).astype(np.float32)
    return Observation(
        stamp_ns=t_ns,
        recv_mono_ns=0,
        seq=seq,
        source=f"service-{pipeline}",
        clock="gnss",
        pipeline=pipeline,
        track_id=track_id,
        status=status,  # type: ignore[arg-type]
        method="profile" if pipeline == "fusion" else "wireframe-motion",
        position_m=(x, y, -depth / 2),
        position_sigma_m=sigma,
        outline_m=Array.from_numpy(outline),
        depth_max_m=depth,
        depth_mean_m=depth / 2,
        area_m2=float(np.pi * radius**2),
        length_m=2 * radius,
        width_m=2 * radius,
        severity_fhwa=None,
        confidence=confidence,
        coverage=0.8,
        newest_sweep_stamp_ns=t_ns,
    )
