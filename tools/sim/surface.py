"""The whole road surface: road base and roughness, potholes (deepest wins) and distractors, evaluated per point."""

from __future__ import annotations

import copy
import math

import numpy as np

from tools.sim.distractors import ALBEDO, INTENSITY, Distractor
from tools.sim.potholes import Pothole
from tools.sim.road import Road
from tools.sim.scenario import Scenario

ASPHALT_INTENSITY = 25.0
PAINT_INTENSITY = 110.0
WATER_INTENSITY = 3.0


class Surface:
    def __init__(self, scenario: Scenario) -> None:
        self.scenario = scenario
        self.road = Road(scenario.road, scenario.heading_deg, scenario.seed)
        self.potholes = [Pothole.build(p, self.road) for p in scenario.potholes]
        self.distractors = [Distractor.build(d, self.road) for d in scenario.distractors]
        self.max_raise_m = max([0.0] + [d.spec.height_m for d in self.distractors]) + 0.01
        self.max_depth_m = max([0.0] + [p.spec.depth_m for p in self.potholes]
                               + [-d.spec.height_m for d in self.distractors]) + 0.01  # fmt: skip

    def around(self, x: float, y: float, radius_m: float) -> Surface:
        """The same surface with only the features within radius_m of (x, y) (cheaper to evaluate there)."""
        sub = copy.copy(self)
        sub.potholes = [p for p in self.potholes if math.hypot(p.cx - x, p.cy - y) < radius_m + p.bound_m]
        sub.distractors = [d for d in self.distractors if math.hypot(d.cx - x, d.cy - y) < radius_m + d.bound_m]
        return sub

    def _near(self, feats: list[Pothole] | list[Distractor], x: np.ndarray, y: np.ndarray,
              pad: float = 0.0) -> list[tuple[Pothole | Distractor, np.ndarray]]:  # fmt: skip
        out: list[tuple[Pothole | Distractor, np.ndarray]] = []
        if x.size == 0:
            return out
        for f in feats:
            b = f.bound_m + pad
            m = (np.abs(x - f.cx) < b) & (np.abs(y - f.cy) < b)
            if m.any():
                out.append((f, np.flatnonzero(m)))
        return out

    def feature_height(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Potholes (visible surface, water included) and distractors relative to the intact road."""
        x = np.ravel(np.asarray(x, dtype=np.float64))
        y = np.ravel(np.asarray(y, dtype=np.float64))
        dep = np.zeros(x.size)
        for f, idx in self._near(self.potholes, x, y):
            assert isinstance(f, Pothole)
            dep[idx] = np.maximum(dep[idx], f.visible_depression(x[idx], y[idx]))
        h = -dep
        for f, idx in self._near(self.distractors, x, y):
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

    def appearance(self, x: np.ndarray, y: np.ndarray, st: tuple[np.ndarray, np.ndarray] | None = None
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
        """(albedo factor, LiDAR intensity, water mask) of surface points (flattened); st: their (s, t) if known."""
        x = np.ravel(np.asarray(x, dtype=np.float64))
        y = np.ravel(np.asarray(y, dtype=np.float64))
        s, t = self.road.st(x, y) if st is None else (np.ravel(st[0]), np.ravel(st[1]))
        paint = self.road.paint(s, t)
        alb = 1.0 + paint * 2.2
        inten = ASPHALT_INTENSITY + paint * (PAINT_INTENSITY - ASPHALT_INTENSITY)
        off = np.abs(t) > self.road.half_width_m + 0.6
        alb = np.where(off, 0.8, alb)
        water = np.zeros(x.size, dtype=bool)
        for f, idx in self._near(self.potholes, x, y):
            assert isinstance(f, Pothole)
            d = f.depression(x[idx], y[idx])
            inside = d > 0
            alb[idx] = np.where(inside, alb[idx] * (0.55 - 0.25 * d / f.spec.depth_m), alb[idx])
            inten[idx] = np.where(inside, 18.0, inten[idx])
            w = f.water(x[idx], y[idx])
            water[idx] |= w
            inten[idx] = np.where(w, WATER_INTENSITY, inten[idx])
        for f, idx in self._near(self.distractors, x, y):
            assert isinstance(f, Distractor)
            m = f.mask(x[idx], y[idx])
            alb[idx] = np.where(m, alb[idx] * ALBEDO[f.spec.kind], alb[idx])
            if f.spec.kind != "shadow":
                inten[idx] = np.where(m, INTENSITY[f.spec.kind], inten[idx])
        return alb, inten, water
