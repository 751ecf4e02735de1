"""Driver alerts: a new pothole seen ahead in the driving path, and a known one (from the queue) ahead.

Both are computed in the vehicle frame of "now": a new one from the observation's vehicle-frame position
moved by the distance driven since its stamp; a known one from its stored position and the current pose.
"""

from __future__ import annotations

from dataclasses import dataclass

from services.tracking.fuse import SEVERITY_RANK
from services.tracking.pose import Pose


@dataclass(frozen=True)
class AlertSpec:
    kind: str  # new | known
    distance_m: float
    time_to_reach_s: float | None
    severity: str
    lateral_offset_m: float
    uuid: str | None = None


def time_to_reach(distance_m: float, speed_mps: float) -> float | None:
    return distance_m / speed_mps if speed_mps > 0.5 else None


def severe_enough(severity: str | None, min_severity: str) -> bool:
    return severity is not None and SEVERITY_RANK.get(severity, -1) >= SEVERITY_RANK[min_severity]


def new_pothole_alert(
    x_m: float,
    y_m: float,
    driven_since_m: float,
    severity: str | None,
    confidence: float,
    *,
    speed_mps: float,
    min_severity: str,
    min_confidence: float,
    path_half_width_m: float,
) -> AlertSpec | None:
    """An alert for a confident observation at or above the severity, ahead and in the driving path."""
    distance = x_m - driven_since_m
    if confidence < min_confidence or not severe_enough(severity, min_severity):
        return None
    if distance <= 0 or abs(y_m) > path_half_width_m:
        return None
    assert severity is not None
    return AlertSpec("new", distance, time_to_reach(distance, speed_mps), severity, y_m)


def known_pothole_alert(
    pose: Pose,
    east_m: float,
    north_m: float,
    severity: str | None,
    uuid: str,
    *,
    horizon_s: float,
    min_severity: str,
    path_half_width_m: float,
    min_lookahead_m: float = 10.0,
) -> AlertSpec | None:
    """An alert for a stored pothole within the next horizon_s of travel along the heading, in the path."""
    if not severe_enough(severity, min_severity):
        return None
    x, y = pose.to_vehicle(east_m, north_m)
    reach = max(min_lookahead_m, pose.speed_mps * horizon_s)
    if x <= 0 or x > reach or abs(y) > path_half_width_m:
        return None
    assert severity is not None
    return AlertSpec("known", x, time_to_reach(x, pose.speed_mps), severity, y, uuid)
