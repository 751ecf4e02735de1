"""Synthetic pothole clouds with exact analytic depth, area and volume (test helper, no test here)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Shape:
    kind: str  # "cylinder", "paraboloid", "cone", "flat"
    radius: float  # plan radius R (m)
    depth: float  # maximum depth h (m)
    wall: float = 0.02  # "flat": width of the steep wall ring (m)

    def depth_at(self, r: np.ndarray) -> np.ndarray:
        R, h = self.radius, self.depth
        if self.kind == "cylinder":
            return np.where(r <= R, h, 0.0)
        if self.kind == "paraboloid":
            return np.clip(h * (1 - (r / R) ** 2), 0.0, None)
        if self.kind == "cone":
            return np.clip(h * (1 - r / R), 0.0, None)
        if self.kind == "flat":  # flat bottom radius R - wall, linear steep wall out to R
            inner = R - self.wall
            return np.where(r <= inner, h, np.clip(h * (R - r) / self.wall, 0.0, None))
        raise ValueError(self.kind)

    @property
    def area(self) -> float:
        return math.pi * self.radius**2

    @property
    def volume(self) -> float:
        R, h = self.radius, self.depth
        if self.kind == "cylinder":
            return math.pi * R**2 * h
        if self.kind == "paraboloid":
            return math.pi * R**2 * h / 2
        if self.kind == "cone":
            return math.pi * R**2 * h / 3
        a = R - self.wall  # linear wall ring: integral of h (R - r) / w * 2 pi r dr over [a, R]
        w = self.wall
        ring = 2 * math.pi * h / w * ((R * (R * R - a * a) / 2) - (R**3 - a**3) / 3)
        return math.pi * a * a * h + ring


def rotation(tilt_deg: float, azimuth_deg: float) -> np.ndarray:
    t, a = math.radians(tilt_deg), math.radians(azimuth_deg)
    ca, sa, ct, st = math.cos(a), math.sin(a), math.cos(t), math.sin(t)
    rz = np.array([[ca, -sa, 0], [sa, ca, 0], [0, 0, 1.0]])
    rx = np.array([[1.0, 0, 0], [0, ct, -st], [0, st, ct]])
    return rz @ rx


def road_cloud(
    shapes: list[tuple[Shape, float, float]],
    *,
    n: int = 60_000,
    size: tuple[float, float] = (2.0, 1.5),
    noise: float = 0.0,
    outliers: float = 0.0,
    tilt_deg: float = 0.0,
    azimuth_deg: float = 0.0,
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0),
    seed: int = 0,
) -> tuple[np.ndarray, np.ndarray]:
    """A rectangular road patch (z up) with potholes at (cx, cy), then tilted and shifted.

    Returns (points (n, 3), rotation used). Noise is Gaussian on the height; outliers are a fraction
    of points displaced vertically by +-(0.05 .. 0.3) m.
    """
    rng = np.random.default_rng(seed)
    x = rng.uniform(-size[0] / 2, size[0] / 2, n)
    y = rng.uniform(-size[1] / 2, size[1] / 2, n)
    z = np.zeros(n)
    for shape, cx, cy in shapes:
        z -= shape.depth_at(np.hypot(x - cx, y - cy))
    z += rng.normal(0.0, noise, n) if noise > 0 else 0.0
    if outliers > 0:
        k = round(outliers * n)
        idx = rng.choice(n, size=k, replace=False)
        z[idx] += rng.choice([-1.0, 1.0], k) * rng.uniform(0.05, 0.3, k)
    R = rotation(tilt_deg, azimuth_deg)
    pts = np.column_stack([x, y, z]) @ R.T + np.asarray(offset)
    return pts, R


def truth_above(shape: Shape, tau: float, n: int = 200_001) -> tuple[float, float, float]:
    """Area, volume and perimeter of the part of ``shape`` deeper than ``tau`` (numeric radial integral)."""
    r = np.linspace(0.0, shape.radius, n)
    d = shape.depth_at(r)
    inside = d > tau
    r_tau = float(r[inside].max()) if inside.any() else 0.0
    dr = r[1] - r[0]
    vol = float(np.sum(np.where(inside, d, 0.0) * 2 * np.pi * r) * dr)
    return math.pi * r_tau**2, vol, 2 * math.pi * r_tau


def boundary_slope(shape: Shape, tau: float) -> float:
    """|d depth / d r| where the depth crosses ``tau`` (inf for a vertical wall)."""
    R, h = shape.radius, shape.depth
    if shape.kind == "cylinder":
        return math.inf
    if shape.kind == "paraboloid":
        r = R * math.sqrt(max(1 - tau / h, 0.0))
        return 2 * h * r / (R * R)
    if shape.kind == "cone":
        return h / R
    return h / shape.wall
