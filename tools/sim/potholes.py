"""Potholes: irregular outlines (an ellipse with a Fourier-perturbed radius) and bowl profiles with steep walls.

In the pothole's own frame (u along its long axis, v across), the outline is r = R(theta) with
R(theta) = ellipse(a, b, theta) * (1 + sum_k c_k cos(k theta + phi_k)), k = 2..5, and the depression below the
intact road is depth * (1 - rho^P) for rho = r / R(theta) < 1 (P = 6: a flat-ish bottom and steep walls).
A water-filled pothole has a flat water surface water_fill * depth above its deepest point.
"""

from __future__ import annotations

import math
import zlib
from dataclasses import dataclass

import numpy as np

from tools.sim.road import Road
from tools.sim.scenario import PotholeSpec

WALL_POWER = 6.0
HARMONICS = (2, 3, 4, 5)


@dataclass(frozen=True)
class Pothole:
    spec: PotholeSpec
    cx: float  # world east of the centre
    cy: float  # world north
    yaw: float  # ENU yaw of the long axis
    coef: tuple[float, ...]
    phase: tuple[float, ...]

    @classmethod
    def build(cls, spec: PotholeSpec, road: Road) -> Pothole:
        x, y = road.point(spec.s_m, spec.t_m)
        rng = np.random.default_rng([spec.harmonics_seed, zlib.crc32(spec.id.encode())])
        raw = rng.uniform(-1, 1, len(HARMONICS)) / np.asarray(HARMONICS, dtype=float)
        coef = raw / max(np.abs(raw).sum(), 1e-9) * spec.irregularity
        phase = rng.uniform(0, 2 * np.pi, len(HARMONICS))
        yaw = float(road.heading(spec.s_m)) + math.radians(spec.yaw_deg)
        return cls(spec, float(x), float(y), yaw, tuple(float(c) for c in coef), tuple(float(p) for p in phase))

    @property
    def bound_m(self) -> float:
        """A radius around the centre outside which the pothole has no effect."""
        return self.spec.length_m / 2 * (1.0 + sum(abs(c) for c in self.coef)) + 1e-3

    def radius(self, theta: np.ndarray) -> np.ndarray:
        a, b = self.spec.length_m / 2, self.spec.width_m / 2
        ell = a * b / np.sqrt((b * np.cos(theta)) ** 2 + (a * np.sin(theta)) ** 2)
        pert = np.ones_like(theta)
        for k, c, ph in zip(HARMONICS, self.coef, self.phase, strict=True):
            pert = pert + c * np.cos(k * theta + ph)
        return ell * pert

    def _local(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        dx, dy = x - self.cx, y - self.cy
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return dx * c + dy * s, -dx * s + dy * c

    def rho(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        u, v = self._local(np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64))
        return np.hypot(u, v) / self.radius(np.arctan2(v, u))

    def depression(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Depth of the bowl below the intact road (>= 0, metres)."""
        rho = self.rho(x, y)
        return np.where(rho < 1.0, self.spec.depth_m * (1.0 - np.minimum(rho, 1.0) ** WALL_POWER), 0.0)

    def visible_depression(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Depth of what a LiDAR sees: the bowl, or the flat water surface where it is filled."""
        d = self.depression(x, y)
        if self.spec.water_fill > 0:
            d = np.minimum(d, self.spec.depth_m * (1.0 - self.spec.water_fill))
        return d

    def water(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """True where the point is on the water surface."""
        if self.spec.water_fill <= 0:
            return np.zeros(np.shape(x), dtype=bool)
        return self.depression(x, y) > self.spec.depth_m * (1.0 - self.spec.water_fill)

    def outline(self, n: int = 96) -> np.ndarray:
        """(n, 2) world east/north of the rim, counter-clockwise."""
        th = np.linspace(0, 2 * np.pi, n, endpoint=False)
        r = self.radius(th)
        u, v = r * np.cos(th), r * np.sin(th)
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return np.stack([self.cx + u * c - v * s, self.cy + u * s + v * c], axis=1)
