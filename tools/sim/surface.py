"""The whole road surface: road base and roughness, potholes (deepest wins) and distractors, evaluated per point."""

from __future__ import annotations

import copy
import math

import numpy as np

from tools.sim.distractors import ALBEDO, INTENSITY, Distractor
from tools.sim.potholes import HARMONICS, WALL_POWER, Pothole
from tools.sim.road import STEP_M, Road
from tools.sim.scenario import Scenario

ASPHALT_INTENSITY = 25.0
PAINT_INTENSITY = 110.0
WATER_INTENSITY = 3.0
PAINT_ALBEDO = 3.2
OFF_ROAD_ALBEDO = 0.8
CHUNK = 8192

Groups = list[tuple[Pothole | Distractor, np.ndarray]]


def pothole_depression(p: Pothole, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """p.depression(x, y) by the same formula without arctan2 and cosines (equal within float rounding, ~1e-17 m).

    With (u, v) the pothole frame, r = |(u, v)| and z = (u + iv) / r = e^(i theta): the ellipse radius is
    a b r / sqrt(b^2 u^2 + a^2 v^2) and cos(k theta + phi) = Re(z^k e^(i phi)), so rho = r / R(theta) =
    sqrt(b^2 u^2 + a^2 v^2) / (a b pert) with pert = 1 + sum c_k Re(z^k e^(i phi_k)). Points off the bounding
    circle are 0 without evaluating it."""
    if x.size > CHUNK:  # temporaries that stay in the cache
        return np.concatenate(
            [pothole_depression(p, x[i : i + CHUNK], y[i : i + CHUNK]) for i in range(0, x.size, CHUNK)]
        )
    assert WALL_POWER == 6.0  # rho^6 below
    dx, dy = x - p.cx, y - p.cy
    c, sn = math.cos(p.yaw), math.sin(p.yaw)
    out = np.zeros(dx.shape)
    inside = np.flatnonzero(dx * dx + dy * dy < p.bound_m * p.bound_m)
    if inside.size == 0:
        return out
    dx, dy = dx[inside], dy[inside]
    u, v = dx * c + dy * sn, -dx * sn + dy * c
    a, b = p.spec.length_m / 2, p.spec.width_m / 2
    r = np.hypot(u, v)
    pos = r > 0
    inv = 1.0 / np.where(pos, r, 1.0)
    zr, zi = np.where(pos, u * inv, 1.0), v * inv
    pert = np.ones(u.shape)
    pr, pi = zr, zi  # z^1
    for k in range(1, max(HARMONICS) + 1):
        if k > 1:
            pr, pi = pr * zr - pi * zi, pr * zi + pi * zr
        if k in HARMONICS:
            j = HARMONICS.index(k)
            pert += p.coef[j] * (pr * math.cos(p.phase[j]) - pi * math.sin(p.phase[j]))
    rho = np.sqrt((b * u) ** 2 + (a * v) ** 2) / (a * b * pert)
    r2 = rho * rho
    out[inside] = np.where(rho < 1.0, p.spec.depth_m * (1.0 - np.minimum(r2 * r2 * r2, 1.0)), 0.0)
    return out


def pothole_visible_depression(p: Pothole, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """p.visible_depression by pothole_depression."""
    d = pothole_depression(p, x, y)
    if p.spec.water_fill > 0:
        d = np.minimum(d, p.spec.depth_m * (1.0 - p.spec.water_fill))
    return d


class Surface:
    def __init__(self, scenario: Scenario) -> None:
        self.scenario = scenario
        self.road = Road(scenario.road, scenario.heading_deg, scenario.seed)
        self.potholes = [Pothole.build(p, self.road) for p in scenario.potholes]
        self.distractors = [Distractor.build(d, self.road) for d in scenario.distractors]
        self.max_raise_m = max([0.0] + [d.spec.height_m for d in self.distractors]) + 0.01
        self.max_depth_m = (
            max([0.0] + [p.spec.depth_m for p in self.potholes] + [-d.spec.height_m for d in self.distractors]) + 0.01
        )

    def around(self, x: float, y: float, radius_m: float) -> Surface:
        """The same surface with only the features within radius_m of (x, y) (cheaper to evaluate there)."""
        sub = copy.copy(self)
        sub.potholes = [p for p in self.potholes if math.hypot(p.cx - x, p.cy - y) < radius_m + p.bound_m]
        sub.distractors = [d for d in self.distractors if math.hypot(d.cx - x, d.cy - y) < radius_m + d.bound_m]
        return sub

    def _near(
        self, feats: list[Pothole] | list[Distractor], x: np.ndarray, y: np.ndarray, pad: float = 0.0
    ) -> list[tuple[Pothole | Distractor, np.ndarray]]:
        out: list[tuple[Pothole | Distractor, np.ndarray]] = []
        if x.size == 0:
            return out
        for f in feats:
            b = f.bound_m + pad
            m = (np.abs(x - f.cx) < b) & (np.abs(y - f.cy) < b)
            if m.any():
                out.append((f, np.flatnonzero(m)))
        return out

    @property
    def height_features(self) -> list[Pothole | Distractor]:
        """The features that change the surface height (potholes and distractors with a height)."""
        return [*self.potholes, *(d for d in self.distractors if d.spec.height_m != 0.0)]

    @staticmethod
    def _within(groups: Groups, x: np.ndarray, y: np.ndarray, kind: type) -> Groups:
        """The (feature, indices) candidates of groups narrowed to each feature's bounding box (as _near does)."""
        out: list[tuple[Pothole | Distractor, np.ndarray]] = []
        for f, idx in groups:
            if not isinstance(f, kind) or idx.size == 0:
                continue
            b = f.bound_m
            m = (np.abs(x[idx] - f.cx) < b) & (np.abs(y[idx] - f.cy) < b)
            if m.any():
                out.append((f, idx[m]))
        return out

    def feature_height(self, x: np.ndarray, y: np.ndarray, groups: Groups | None = None) -> np.ndarray:
        """Potholes (visible surface, water included) and distractors relative to the intact road.

        groups: optional (feature, point indices) candidates, in this surface's feature order; every point within
        a feature's bounding box must be among its candidates (then the result equals the one without groups,
        at the cost of the candidates only)."""
        x = np.ravel(np.asarray(x, dtype=np.float64))
        y = np.ravel(np.asarray(y, dtype=np.float64))
        pots = self._near(self.potholes, x, y) if groups is None else self._within(groups, x, y, Pothole)
        dists = self._near(self.distractors, x, y) if groups is None else self._within(groups, x, y, Distractor)
        dep = np.zeros(x.size)
        for f, idx in pots:
            assert isinstance(f, Pothole)
            dep[idx] = np.maximum(dep[idx], pothole_visible_depression(f, x[idx], y[idx]))
        h = -dep
        for f, idx in dists:
            assert isinstance(f, Distractor)
            h[idx] += f.height(x[idx], y[idx])
        return h

    def base_height(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        s, t = self.road.st(x, y)
        return self.road.base_height_st(s, t)

    def height(self, x: np.ndarray, y: np.ndarray, roughness: bool = True) -> np.ndarray:
        x = np.asarray(x, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        z = self.base_height(x, y) + self.feature_height(x, y).reshape(x.shape)
        if roughness:
            z = z + self.road.roughness(x, y)
        return z

    def near_features(self, x: np.ndarray, y: np.ndarray, pad: float) -> np.ndarray:
        """True for points within pad of any feature with a height (where a plane hit needs a ray march)."""
        x = np.ravel(x)
        y = np.ravel(y)
        m = np.zeros(x.size, dtype=bool)
        for _f, idx in self._near(self.potholes, x, y, pad) + self._near(
            [d for d in self.distractors if d.spec.height_m != 0.0], x, y, pad
        ):
            m[idx] = True
        return m

    def road_albedo(self, paint: np.ndarray, t: np.ndarray) -> np.ndarray:
        """Camera albedo factor of the intact road: asphalt 1, paint 3.2, off the road 0.8 (dtype of t)."""
        alb = np.where(paint > 0, np.asarray(PAINT_ALBEDO, t.dtype), np.asarray(1.0, t.dtype))
        return np.where(np.abs(t) > self.road.half_width_m + 0.6, np.asarray(OFF_ROAD_ALBEDO, t.dtype), alb)

    def route_st(self, x: np.ndarray, y: np.ndarray, s_hint: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """(s, t) of world points near s_hint (within tens of metres): the road.st projection, found without
        the tree: the sample nearest the projection on the hint's tangent, then on that sample's tangent
        (twice). Equal to road.st but where the nearest sample is a tie (then within curvature * |t| * STEP_M)."""
        road = self.road
        x = np.ravel(np.asarray(x, dtype=np.float64))
        y = np.ravel(np.asarray(y, dtype=np.float64))
        last = road.s.size - 1
        j = np.clip(np.rint((np.asarray(s_hint, dtype=np.float64) - road.s[0]) / STEP_M), 0, last).astype(np.intp)
        j = np.broadcast_to(j, x.shape)
        for _ in range(3):
            c, sn = np.cos(road.psi[j]), np.sin(road.psi[j])
            s = road.s[j] + (x - road.xy[j, 0]) * c + (y - road.xy[j, 1]) * sn
            j = np.clip(np.rint((s - road.s[0]) / STEP_M), 0, last).astype(np.intp)
        dx, dy = x - road.xy[j, 0], y - road.xy[j, 1]
        c, sn = np.cos(road.psi[j]), np.sin(road.psi[j])
        return road.s[j] + dx * c + dy * sn, -dx * sn + dy * c

    def appearance(
        self,
        x: np.ndarray,
        y: np.ndarray,
        st: tuple[np.ndarray, np.ndarray] | None = None,
        groups: Groups | None = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(albedo factor, LiDAR intensity, water mask) of surface points (flattened); st: their (s, t) if known;
        groups: (feature, indices) candidates as for feature_height (all features, not only those with a height)."""
        x = np.ravel(np.asarray(x, dtype=np.float64))
        y = np.ravel(np.asarray(y, dtype=np.float64))
        s, t = self.road.st(x, y) if st is None else (np.ravel(st[0]), np.ravel(st[1]))
        paint = self.road.paint(s, t)
        alb = self.road_albedo(paint, t)
        inten = ASPHALT_INTENSITY + paint * (PAINT_INTENSITY - ASPHALT_INTENSITY)
        water = np.zeros(x.size, dtype=bool)
        pots = self._near(self.potholes, x, y) if groups is None else self._within(groups, x, y, Pothole)
        dists = self._near(self.distractors, x, y) if groups is None else self._within(groups, x, y, Distractor)
        for f, idx in pots:
            assert isinstance(f, Pothole)
            d = pothole_depression(f, x[idx], y[idx])
            inside = d > 0
            alb[idx] = np.where(inside, alb[idx] * (0.55 - 0.25 * d / f.spec.depth_m), alb[idx])
            inten[idx] = np.where(inside, 18.0, inten[idx])
            w = d > f.spec.depth_m * (1.0 - f.spec.water_fill) if f.spec.water_fill > 0 else np.zeros(idx.size, bool)
            water[idx] |= w
            inten[idx] = np.where(w, WATER_INTENSITY, inten[idx])
        for f, idx in dists:
            assert isinstance(f, Distractor)
            m = f.mask(x[idx], y[idx])
            alb[idx] = np.where(m, alb[idx] * ALBEDO[f.spec.kind], alb[idx])
            if f.spec.kind != "shadow":
                inten[idx] = np.where(m, INTENSITY[f.spec.kind], inten[idx])
        return alb, inten, water
