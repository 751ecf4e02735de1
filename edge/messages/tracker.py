"""Messages published by the tracker: the tracked pothole and the driver alert."""

from __future__ import annotations

from typing import Literal

from edge.messages.base import Message


class Pothole(Message, tag="Pothole"):
    """One tracked pothole on the map (WGS84), as stored in the queue."""

    uuid: str
    lat_deg: float
    lon_deg: float
    position_sigma_m: float
    status: Literal["tracking", "stored", "updated"]
    depth_max_m: float | None = None
    depth_mean_m: float | None = None
    area_m2: float | None = None
    volume_m3: float | None = None
    length_m: float | None = None
    width_m: float | None = None
    severity_fhwa: str | None = None
    severity_astm: str | None = None
    observations: int = 0
    pipelines: list[str] = []
    first_seen_ns: int = 0
    last_seen_ns: int = 0


class Alert(Message, tag="Alert"):
    """A warning for the driver: a pothole ahead in the driving path."""

    kind: Literal["new", "known"]
    distance_m: float
    time_to_reach_s: float | None
    severity: str
    lateral_offset_m: float
    uuid: str | None = None
    lat_deg: float | None = None
    lon_deg: float | None = None
    newest_sensor_stamp_ns: int | None = None
