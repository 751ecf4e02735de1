"""A pipeline alone inside the whole system: its final observations placed by the drive's TRUE trajectory.

`pothole eval` scores the tracker's records, which GNSS places (the simulated receiver carries a 0.5 m bias per
axis, constant over a drive). Placing the same drive's recorded observations with the simulator's own vehicle
pose instead leaves the GNSS error and the tracker out: what remains is what the pipeline's process found while
running with everything else (load, real wire formats, clocks). The gap between the two is the placement's share.

Observation stamps are device times rebased by ``sim play`` so that drive time 0 is ``wall_start_s``.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import Any

import numpy as np

from edge.messages import Message, Observation
from tools.sim.geo import Anchor
from tools.sim.scenario import Scenario
from tools.sim.surface import Surface
from tools.sim.vehicle import Trajectory


class TruePose:
    """The simulated vehicle's true pose over drive time: vehicle-frame points (x forward, y left) to the world
    (ENU metres about the scenario's origin, or lat/lon) and back."""

    def __init__(self, traj: Trajectory, anchor: Anchor) -> None:
        self.traj = traj
        self.anchor = anchor

    @classmethod
    def of(cls, sc: Scenario) -> TruePose:
        return cls(Trajectory(Surface(sc), sc.vehicle, sc.seed), Anchor(sc.origin_lat_deg, sc.origin_lon_deg))

    def _pose(self, t_s: float) -> tuple[float, float, float, float]:
        p = self.traj.pose(t_s)
        yaw = float(p.yaw[0])
        return float(p.x[0]), float(p.y[0]), math.cos(yaw), math.sin(yaw)

    def world(self, t_s: float, xy: np.ndarray) -> np.ndarray:
        """(N, 2) east, north of vehicle-frame points at drive time ``t_s``."""
        px, py, c, s = self._pose(t_s)
        return np.column_stack([px + c * xy[:, 0] - s * xy[:, 1], py + s * xy[:, 0] + c * xy[:, 1]])

    def latlon(self, t_s: float, xy: np.ndarray) -> np.ndarray:
        """(N, 2) lat, lon of vehicle-frame points at drive time ``t_s``."""
        en = self.world(t_s, xy)
        lat, lon = self.anchor.to_latlon(en[:, 0], en[:, 1])
        return np.column_stack([np.asarray(lat, dtype=float), np.asarray(lon, dtype=float)])

    def vehicle(self, t_s: float, east: float, north: float) -> tuple[float, float]:
        """The vehicle-frame (x, y) of a world point at drive time ``t_s`` (the inverse of :meth:`world`)."""
        px, py, c, s = self._pose(t_s)
        dx, dy = east - px, north - py
        return c * dx + s * dy, -s * dx + c * dy


def placed_by_truth(
    sc: Scenario, messages: Iterable[Message], pipeline: str, wall_start_s: float, pose: TruePose | None = None
) -> list[dict[str, Any]]:
    """The matcher's found list of ``pipeline``'s final observations, each placed at its stamp by the true pose.
    A track published final more than once counts by its last final."""
    tp = pose or TruePose.of(sc)
    last: dict[int, Observation] = {}
    for m in messages:
        if isinstance(m, Observation) and m.pipeline == pipeline and m.status == "final":
            last[m.track_id] = m
    out: list[dict[str, Any]] = []
    for o in last.values():
        t = o.stamp_ns / 1e9 - wall_start_s
        centre = tp.latlon(t, np.array([[o.position_m[0], o.position_m[1]]]))[0]
        item: dict[str, Any] = {
            "id": f"{pipeline}-{o.track_id}",
            "lat": float(centre[0]),
            "lon": float(centre[1]),
            "depth_max_m": o.depth_max_m if o.depth_kind == "metric" else None,
            "area_m2": o.area_m2,
            "volume_m3": o.volume_m3,
            "severity_fhwa": o.severity_fhwa,
            "score": o.score,
            "confidence": o.confidence,
            "coverage": o.coverage,
        }
        ol = o.outline_m.to_numpy()
        if ol.shape[0] >= 3:
            item["outline"] = tp.latlon(t, ol.astype(np.float64)).tolist()
        out.append(item)
    return out
