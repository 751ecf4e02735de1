"""Messages published by the drivers (sensor data, in the sensor's frame)."""

from __future__ import annotations

from typing import Literal

from edge.messages.base import Array, Message

FixQuality = Literal["none", "gps", "dgps", "pps", "rtk_fixed", "rtk_float", "dead_reckoning", "manual", "simulated"]
PpsState = Literal["absent", "searching", "locked", "error", "not_configured"]


class CameraFrame(Message, tag="CameraFrame"):
    """One camera image. encoding bgr8: image is (H, W, 3) uint8; jpeg: image is (nbytes,) uint8 JPEG data."""

    width: int
    height: int
    encoding: Literal["bgr8", "jpeg"]
    image: Array
    frame_index: int = 0


class LidarScan(Message, tag="LidarScan"):
    """One LiDAR rotation in the sensor frame.

    xyz: (N, 3) float32 metres; t_offset_s: (N,) float32 seconds of each point after stamp_ns;
    ring: (N,) uint8 laser index (ordered by elevation); intensity: (N,) uint8;
    return_type: (N,) uint8 (0 strongest/single, 1 last, 2 second strongest in dual return).
    """

    model: Literal["VLP-16", "VLP-32C", "HDL-32E"]
    return_mode: Literal["strongest", "last", "dual"]
    xyz: Array
    t_offset_s: Array
    ring: Array
    intensity: Array
    return_type: Array
    packets: int = 0
    gaps: int = 0
    device_time_us: int = 0  # device microseconds past the hour of the first firing


class LidarPosition(Message, tag="LidarPosition"):
    """The LiDAR's position packet: its PPS state and the NMEA sentence it carries."""

    pps: PpsState
    nmea: str = ""
    device_time_us: int = 0


class GnssFix(Message, tag="GnssFix"):
    """One merged GNSS epoch (RMC, GGA, VTG, GST, GSA). utc_ns is the receiver's UTC time of the fix."""

    utc_ns: int
    valid: bool
    mode: int  # 0 unknown, 1 no fix, 2 2D, 3 3D (gpsd's TPV mode)
    quality: FixQuality
    lat_deg: float | None = None
    lon_deg: float | None = None
    alt_m: float | None = None
    speed_mps: float | None = None
    course_deg: float | None = None
    hdop: float | None = None
    satellites: int | None = None
    h_acc_m: float | None = None


class TimeStatus(Message, tag="TimeStatus"):
    """The host-to-GNSS clock offset (host wall minus GNSS UTC at receipt), its jitter and the PPS state."""

    offset_ns: int
    jitter_ns: int
    pps: PpsState
    synced: bool


class VehicleSpeed(Message, tag="VehicleSpeed"):
    """Vehicle speed (m/s, forward positive) and yaw rate (rad/s, counter-clockwise positive) when known."""

    speed_mps: float
    yaw_rate_rps: float | None = None
    signal: str = ""
