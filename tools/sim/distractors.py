"""Distractors: what makes a road hard. Manhole covers, patches, speed humps, drains, joints, cracks, ruts, shadows.

Each is a shape in its own frame (u along the road at its place, v across), with a signed height (negative:
recessed), a camera albedo factor and a LiDAR intensity. None of them is a pothole; a pipeline that reports one
as a pothole scores a false positive.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tools.sim.road import Road
from tools.sim.scenario import DistractorSpec

ALBEDO = {
    "manhole": 0.55,
    "patch": 0.72,
    "speed_hump": 1.15,
    "drain": 0.3,
    "joint": 0.45,
    "crack": 0.35,
    "rut": 0.9,
    "shadow": 0.4,
}
INTENSITY = {
    "manhole": 90.0,
    "patch": 14.0,
    "speed_hump": 30.0,
    "drain": 60.0,
    "joint": 12.0,
    "crack": 10.0,
    "rut": 20.0,
    "shadow": 22.0,
}


@dataclass(frozen=True)
class Distractor:
    spec: DistractorSpec
    cx: float
    cy: float
    yaw: float

    @classmethod
    def build(cls, spec: DistractorSpec, road: Road) -> Distractor:
        x, y = road.point(spec.s_m, spec.t_m)
        return cls(spec, float(x), float(y), float(road.heading(spec.s_m)) + math.radians(spec.yaw_deg))

    @property
    def bound_m(self) -> float:
        return math.hypot(self.spec.length_m, self.spec.width_m) / 2 + 0.05

    def _local(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        dx, dy = np.asarray(x, dtype=np.float64) - self.cx, np.asarray(y, dtype=np.float64) - self.cy
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return dx * c + dy * s, -dx * s + dy * c

    def mask(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """True on the distractor's footprint."""
        u, v = self._local(x, y)
        L, W = self.spec.length_m / 2, self.spec.width_m / 2
        k = self.spec.kind
        if k == "manhole":
            return np.hypot(u, v) < L
        if k == "shadow":
            return (u / L) ** 2 + (v / W) ** 2 < 1.0 + 0.15 * np.sin(5 * np.arctan2(v, u))
        if k == "crack":
            return (np.abs(u) < L) & (np.abs(v - 0.03 * np.sin(u * 4.0)) < W)
        return (np.abs(u) < L) & (np.abs(v) < W)

    def height(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Signed height added to the road surface (metres)."""
        k = self.spec.kind
        h = self.spec.height_m
        if k == "shadow" or h == 0.0:
            return np.zeros(np.shape(x))
        u, v = self._local(x, y)
        m = self.mask(x, y)
        L, W = self.spec.length_m / 2, self.spec.width_m / 2
        if k == "speed_hump":
            return np.where(m, h * np.cos(np.pi * u / (2 * L)) ** 2, 0.0)
        if k == "rut":
            taper = np.clip((L - np.abs(u)) / 1.0, 0.0, 1.0)
            return np.where(m, h * np.cos(np.pi * v / (2 * W)) ** 2 * taper, 0.0)
        if k == "drain":
            bars = np.mod(u, 0.06) < 0.015
            return np.where(m & ~bars, h, 0.0)
        return np.where(m, h, 0.0)
