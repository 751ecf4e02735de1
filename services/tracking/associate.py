"""Observations -> tracks: by outline overlap, else by centre distance within a gate from their uncertainty.

Within one pass the pose error is common to all observations (the same GNSS error moves them together), so
the gate between an observation and a track uses the observations' own sigmas: 3 sigma, capped at gate_m.
A pipeline's own track_id is a strong hint too: the same (pipeline, track_id) joins its track unless it is
farther than gate_m. Outlines are compared as convex polygons (OpenCV intersectConvexConvex).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from services.tracking.georef import PlacedObservation

GATE_SIGMAS = 3.0
MIN_OVERLAP = 0.1  # intersection over the smaller outline


@dataclass
class Track:
    id: int
    members: list[PlacedObservation] = field(default_factory=list)
    east_m: float = 0.0
    north_m: float = 0.0
    rel_sigma_m: float = 1.0
    hull: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), np.float32))
    keys: set[tuple[str, int]] = field(default_factory=set)
    alerted_severity: int = -1
    known_uuid: str | None = None
    passed_ns: int | None = None  # data time at which the vehicle was first seen past it

    def add(self, p: PlacedObservation) -> None:
        self.members.append(p)
        self.keys.add((p.obs.pipeline, p.obs.track_id))
        w = np.array([1.0 / m.rel_sigma_m**2 for m in self.members])
        e = np.array([m.east_m for m in self.members])
        n = np.array([m.north_m for m in self.members])
        # robust centre: weighted mean of the members within 3 sigma of the weighted median
        me, mn = _wmedian(e, w), _wmedian(n, w)
        d = np.hypot(e - me, n - mn)
        rs = np.array([m.rel_sigma_m for m in self.members])
        keep = d <= np.maximum(GATE_SIGMAS * rs, 0.05)
        if not keep.any():
            keep[:] = True
        self.east_m = float(np.average(e[keep], weights=w[keep]))
        self.north_m = float(np.average(n[keep], weights=w[keep]))
        self.rel_sigma_m = float(max(0.02, 1.0 / math.sqrt(w[keep].sum())))
        if len(p.outline_enu) >= 3:
            self.hull = p.outline_enu.astype(np.float32)  # the newest outline: the one seen closest

    @property
    def newest(self) -> PlacedObservation:
        return self.members[-1]


def _wmedian(v: np.ndarray, w: np.ndarray) -> float:
    order = np.argsort(v)
    cw = np.cumsum(w[order])
    return float(v[order][np.searchsorted(cw, cw[-1] / 2)])


def overlap(a: np.ndarray, b: np.ndarray) -> float:
    """Intersection area over the smaller convex hull's area (0 when either has no outline)."""
    if len(a) < 3 or len(b) < 3:
        return 0.0
    ha = cv2.convexHull(a.astype(np.float32))
    hb = cv2.convexHull(b.astype(np.float32))
    inter, _ = cv2.intersectConvexConvex(ha, hb)
    smaller = min(cv2.contourArea(ha), cv2.contourArea(hb))
    return float(inter) / smaller if smaller > 0 else 0.0


class Associator:
    """Holds the open tracks of this pass and assigns each placed observation to one (or a new one)."""

    def __init__(self, gate_m: float) -> None:
        self.gate_m = gate_m
        self.tracks: dict[int, Track] = {}
        self._ids = itertools.count(1)

    def gate(self, p: PlacedObservation, t: Track) -> float:
        return min(self.gate_m, GATE_SIGMAS * math.hypot(p.rel_sigma_m, t.rel_sigma_m))

    def assign(self, p: PlacedObservation) -> Track:
        best: tuple[float, Track] | None = None
        for t in self.tracks.values():
            d = math.hypot(p.east_m - t.east_m, p.north_m - t.north_m)
            if d > self.gate_m:
                continue
            ov = overlap(p.outline_enu, t.hull)
            same_id = (p.obs.pipeline, p.obs.track_id) in t.keys
            if (ov >= MIN_OVERLAP and d <= self.gate(p, t) * 2) or d <= self.gate(p, t) or same_id:
                # prefer overlap, then the same pipeline candidate, then the nearest (normalised) centre
                score = (1.0 - min(ov, 1.0)) + (0.0 if same_id else 0.5) + d / max(self.gate(p, t), 1e-3)
                if best is None or score < best[0]:
                    best = (score, t)
        if best is not None:
            track = best[1]
        else:
            track = Track(next(self._ids))
            self.tracks[track.id] = track
        track.add(p)
        return track

    def pop(self, track_id: int) -> Track:
        return self.tracks.pop(track_id)
