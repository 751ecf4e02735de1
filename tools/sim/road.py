"""The road: a route polyline with curves in local ENU metres, and its procedural surface.

Heights are functions evaluated where they are needed (a ray's landing point, a pixel), never a grid:
base(s, t) = grade * s - cross_slope * |t| (a crowned two-lane road), plus mm-scale asphalt roughness (a sum
of sinusoids fixed in world coordinates). (s, t) of a world point: distance along the route and offset
from the centre line (left positive), found by the nearest centre-line sample (every 0.25 m) and a
projection on its tangent.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial import cKDTree

from tools.sim.scenario import RoadSpec

STEP_M = 0.25
MARGIN_BEFORE_M = 60.0  # the route extends behind the start and past the end, so every ray finds road
MARGIN_AFTER_M = 150.0
PAINT_WIDTH_M = 0.15


class Road:
    def __init__(self, spec: RoadSpec, heading_deg: float, seed: int) -> None:
        self.spec = spec
        s = np.arange(-MARGIN_BEFORE_M, spec.length_m + MARGIN_AFTER_M + STEP_M, STEP_M)
        kappa = np.zeros_like(s)
        for c in spec.curves:
            kappa[(s >= c.start_m) & (s < c.start_m + c.length_m)] += c.curvature_per_m
        yaw0 = math.radians(90.0 - heading_deg)  # ENU yaw of the start (counter-clockwise from east)
        i0 = int(np.searchsorted(s, 0.0))
        psi = np.concatenate([[0.0], np.cumsum(kappa[:-1] * STEP_M)])
        psi = psi - psi[i0] + yaw0
        mid = (psi[:-1] + psi[1:]) / 2
        xy = np.zeros((s.size, 2))
        xy[1:, 0] = np.cumsum(np.cos(mid) * STEP_M)
        xy[1:, 1] = np.cumsum(np.sin(mid) * STEP_M)
        xy -= xy[i0]
        self.s = s
        self.xy = xy
        self.psi = psi
        self._tree = cKDTree(xy)
        rng = np.random.default_rng([seed, 0x40AD])
        k = 12
        wl = np.geomspace(0.05, 0.8, k)
        ang = rng.uniform(0, np.pi, k)
        self._kx = 2 * np.pi / wl * np.cos(ang)
        self._ky = 2 * np.pi / wl * np.sin(ang)
        self._ph = rng.uniform(0, 2 * np.pi, k)
        amp = wl
        self._amp = amp / np.sqrt((amp**2).sum() / 2) * spec.roughness_m  # rms = roughness_m

    @property
    def half_width_m(self) -> float:
        return self.spec.lanes * self.spec.lane_width_m / 2

    def lane_center_t(self, lane: int) -> float:
        """t of a lane's centre: lane 0 is the right-hand lane (the vehicle's direction)."""
        return -self.spec.lane_width_m / 2 - lane * self.spec.lane_width_m

    def point(self, s_m: np.ndarray | float, t_m: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """World (east, north) of route coordinates."""
        s_a = np.asarray(s_m, dtype=np.float64)
        t_a = np.asarray(t_m, dtype=np.float64)
        x = np.interp(s_a, self.s, self.xy[:, 0])
        y = np.interp(s_a, self.s, self.xy[:, 1])
        psi = np.interp(s_a, self.s, self.psi)
        return x - np.sin(psi) * t_a, y + np.cos(psi) * t_a

    def heading(self, s_m: np.ndarray | float) -> np.ndarray:
        """ENU yaw (rad, counter-clockwise from east) of the route at s."""
        return np.interp(np.asarray(s_m, dtype=np.float64), self.s, self.psi)

    def st(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Route coordinates (s, t) of world points."""
        pts = np.stack([np.ravel(x), np.ravel(y)], axis=1)
        _, idx = self._tree.query(pts, workers=1)
        dx = pts[:, 0] - self.xy[idx, 0]
        dy = pts[:, 1] - self.xy[idx, 1]
        c, sn = np.cos(self.psi[idx]), np.sin(self.psi[idx])
        s = self.s[idx] + dx * c + dy * sn
        t = -dx * sn + dy * c
        return s.reshape(np.shape(x)), t.reshape(np.shape(x))

    def base_height_st(self, s: np.ndarray, t: np.ndarray) -> np.ndarray:
        """The intact road surface (grade and crown), without roughness."""
        return self.spec.grade * s - self.spec.cross_slope * np.abs(t)

    def roughness(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """mm-scale asphalt texture height, fixed in world coordinates."""
        x = np.asarray(x, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        out = np.zeros(np.broadcast(x, y).shape)
        for kx, ky, ph, a in zip(self._kx, self._ky, self._ph, self._amp, strict=True):
            out += a * np.sin(kx * x + ky * y + ph)
        return out

    def paint(self, s: np.ndarray, t: np.ndarray) -> np.ndarray:
        """1.0 on lane paint (edge lines, a dashed centre line), else 0.0."""
        half = self.half_width_m
        edge = np.abs(np.abs(t) - (half - PAINT_WIDTH_M)) < PAINT_WIDTH_M / 2
        centre = (np.abs(t) < PAINT_WIDTH_M / 2) & (np.mod(s, 12.0) < 3.0)
        return (edge | centre).astype(np.float64)
