"""An Observation placed in local ENU: its centre, outline, uncertainty, and the pose that placed it."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from edge.messages import Observation
from services.tracking.pose import Pose


@dataclass
class PlacedObservation:
    obs: Observation
    east_m: float
    north_m: float
    rel_sigma_m: float  # the observation's own (pipeline) uncertainty: what separates neighbours in one pass
    sigma_m: float  # absolute: with the pose's uncertainty
    outline_enu: np.ndarray  # (K, 2) east, north
    georef: str

    @property
    def newest_sensor_stamp_ns(self) -> int:
        stamps = [s for s in (self.obs.newest_sweep_stamp_ns, self.obs.newest_frame_stamp_ns) if s is not None]
        return max(stamps) if stamps else self.obs.stamp_ns


def place(obs: Observation, pose: Pose) -> PlacedObservation:
    x, y, _z = obs.position_m
    e, n = pose.to_enu(x, y)
    outline = obs.outline_m.to_numpy().astype(np.float64).reshape(-1, 2) if obs.outline_m.shape[0] else None
    if outline is not None and len(outline) >= 3 and np.all(np.isfinite(outline)):
        s, c = math.sin(pose.heading_rad), math.cos(pose.heading_rad)
        oe = pose.east_m + outline[:, 0] * s - outline[:, 1] * c
        on = pose.north_m + outline[:, 0] * c + outline[:, 1] * s
        outline_enu = np.stack([oe, on], axis=1)
    else:
        outline_enu = np.zeros((0, 2))
    rel = max(0.02, float(obs.position_sigma_m))
    return PlacedObservation(obs, e, n, rel, math.hypot(rel, pose.sigma_m), outline_enu, pose.georef)
