"""The key table of the brief: ``pothole/v1/<vehicle>/<kind>/<name>/<stream>``, most variable part last."""

from __future__ import annotations

PREFIX = "pothole/v1"


def _check(part: str, what: str) -> str:
    if not part or any(c in part for c in "/*?#$ "):
        raise ValueError(f"invalid {what} {part!r} for a key expression")
    return part


def key(vehicle: str, kind: str, name: str, stream: str) -> str:
    return "/".join(
        (PREFIX, _check(vehicle, "vehicle"), _check(kind, "kind"), _check(name, "name"), _check(stream, "stream"))
    )


def camera_frame(vehicle: str, camera: str) -> str:
    return key(vehicle, "camera", camera, "frame")


def lidar_scan(vehicle: str, lidar: str) -> str:
    return key(vehicle, "lidar", lidar, "scan")


def lidar_position(vehicle: str, lidar: str) -> str:
    return key(vehicle, "lidar", lidar, "position")


def gnss_fix(vehicle: str, gnss: str) -> str:
    return key(vehicle, "gnss", gnss, "fix")


def gnss_time(vehicle: str, gnss: str) -> str:
    return key(vehicle, "gnss", gnss, "time")


def vehicle_speed(vehicle: str, can: str) -> str:
    return key(vehicle, "vehicle", can, "speed")


def detector_boxes(vehicle: str, camera: str) -> str:
    return key(vehicle, "detector", camera, "boxes")


def observation(vehicle: str, pipeline: str) -> str:
    return key(vehicle, "observation", pipeline, "pothole")


def coverage(vehicle: str, pipeline: str) -> str:
    """A pipeline's coverage watermark (how far along the road it has finished looking)."""
    return key(vehicle, "observation", pipeline, "coverage")


def tracker_pothole(vehicle: str) -> str:
    return key(vehicle, "tracker", "main", "pothole")


def tracker_alert(vehicle: str) -> str:
    return key(vehicle, "tracker", "main", "alert")


def health(vehicle: str, process: str) -> str:
    return key(vehicle, "health", process, "status")


def all_health(vehicle: str) -> str:
    return f"{PREFIX}/{_check(vehicle, 'vehicle')}/health/*/status"


def liveliness(vehicle: str, process: str) -> str:
    return key(vehicle, "alive", process, "token")


def all_liveliness(vehicle: str) -> str:
    return f"{PREFIX}/{_check(vehicle, 'vehicle')}/alive/*/token"


def process_of_liveliness(keyexpr: str) -> str:
    """The process name in a liveliness key (``.../alive/<process>/token``)."""
    parts = keyexpr.split("/")
    return parts[-2] if len(parts) >= 2 else keyexpr
