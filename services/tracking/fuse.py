"""Robust weighted fusion of a track's measurements, and the merge of a pass into a stored record.

Each measurement is the weighted median of the observations that carry it; the weight is
coverage x confidence x the method's weight x 2 for a pipeline's final estimate; once a track holds a final
observation its provisional ones (measured from afar) no longer count. Metric quantities (depth,
volume) come only from observations whose depth is metric. Severity follows from the fused depth and size
through edge.severity (the one place it is decided); a track without metric depth takes the weighted vote
of its observations' classes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from edge.severity import astm_severity, fhwa_severity
from services.tracking.associate import Track

METHOD_WEIGHT: dict[str, float] = {
    "profile": 1.0,
    "profile+box": 1.0,
    "box-kmeans": 0.8,
    "camera-only": 0.4,
    "wireframe-motion": 0.3,
}
SCORE_CLASS_TO_FHWA = {"minor": "low", "moderate": "moderate", "severe": "high"}
SEVERITY_RANK = {"low": 0, "moderate": 1, "high": 2}


@dataclass
class Fused:
    east_m: float
    north_m: float
    sigma_m: float
    depth_max_m: float | None
    depth_mean_m: float | None
    area_m2: float | None
    volume_m3: float | None
    length_m: float | None
    width_m: float | None
    severity_fhwa: str | None
    severity_astm: str | None
    score: float | None
    confidence: float
    observations: int
    pipelines: list[str]
    first_seen_ns: int
    last_seen_ns: int
    georef: str


def weight(method: str, coverage: float, confidence: float, final: bool) -> float:
    w = METHOD_WEIGHT.get(method, 0.5) * max(0.05, min(1.0, coverage)) * max(0.05, min(1.0, confidence))
    return w * (2.0 if final else 1.0)


def wmedian(values: list[float], weights: list[float]) -> float | None:
    pairs = [(v, w) for v, w in zip(values, weights, strict=True) if v is not None and math.isfinite(v) and w > 0]
    if not pairs:
        return None
    v = np.array([p[0] for p in pairs])
    w = np.array([p[1] for p in pairs])
    order = np.argsort(v)
    cw = np.cumsum(w[order])
    return float(v[order][np.searchsorted(cw, cw[-1] / 2)])


def observation_severity(
    severity_fhwa: str | None,
    score_class: str | None,
    depth_max_m: float | None = None,
    width_m: float | None = None,
    metric: bool = True,
) -> str | None:
    """One observation's FHWA class: its own, else from its metric depth, else from its score class."""
    if severity_fhwa in SEVERITY_RANK:
        return severity_fhwa
    if metric and depth_max_m is not None and math.isfinite(depth_max_m) and depth_max_m >= 0:
        w = width_m if width_m is not None and math.isfinite(width_m) and width_m >= 0 else 0.15
        sev = fhwa_severity(depth_max_m, w)
        if sev is not None:
            return sev
    return SCORE_CLASS_TO_FHWA.get(score_class or "")


def fuse(track: Track, pose_sigma_m: float) -> Fused:
    ms = track.members
    w = [weight(m.obs.method, m.obs.coverage, m.obs.confidence, m.obs.status == "final") for m in ms]
    if any(m.obs.status == "final" for m in ms):
        # a provisional estimate was made from afar (part of the bowl seen): once a final one exists it only
        # counts for association and alerts, not for the measurements
        w = [wi if m.obs.status == "final" else 0.0 for wi, m in zip(w, ms, strict=True)]
    metric = [m.obs.depth_kind == "metric" for m in ms]
    wm = [wi if is_m else 0.0 for wi, is_m in zip(w, metric, strict=True)]

    def field(name: str, weights: list[float]) -> float | None:
        return wmedian([getattr(m.obs, name) for m in ms], weights)

    depth_max = field("depth_max_m", wm)
    length, width = field("length_m", w), field("width_m", w)
    fhwa = astm = None
    if depth_max is not None:
        plan = min(v for v in (length, width) if v is not None) if (length or width) else 0.15
        fhwa = fhwa_severity(depth_max, plan)
        diameter = max(v for v in (length, width) if v is not None) if (length or width) else 0.0
        if diameter:
            try:
                astm = astm_severity(depth_max, diameter)
            except ValueError:
                astm = None
    if fhwa is None:  # no metric depth: the weighted vote of the observations' classes
        votes: dict[str, float] = {}
        for m, wi in zip(ms, w, strict=True):
            s = observation_severity(m.obs.severity_fhwa, m.obs.score_class)
            if s is not None:
                votes[s] = votes.get(s, 0.0) + wi
        fhwa = max(votes, key=lambda k: votes[k]) if votes else None
    georefs = {m.georef for m in ms}
    return Fused(
        east_m=track.east_m,
        north_m=track.north_m,
        # the pose error is common to the whole pass: it does not average out
        sigma_m=math.hypot(track.rel_sigma_m, pose_sigma_m),
        depth_max_m=depth_max,
        depth_mean_m=field("depth_mean_m", wm),
        area_m2=field("area_m2", w),
        volume_m3=field("volume_m3", wm),
        length_m=length,
        width_m=width,
        severity_fhwa=fhwa,
        severity_astm=astm,
        score=field("score", w),
        confidence=max(m.obs.confidence for m in ms),
        observations=len(ms),
        pipelines=sorted({m.obs.pipeline for m in ms}),
        first_seen_ns=min(m.obs.stamp_ns for m in ms),
        last_seen_ns=max(m.obs.stamp_ns for m in ms),
        georef=georefs.pop() if len(georefs) == 1 else "mixed",
    )


def merge_position(
    old_lat: float, old_lon: float, old_sigma: float, new_lat: float, new_lon: float, new_sigma: float
) -> tuple[float, float, float]:
    """Inverse-variance mean of a stored position and this pass's (passes' GNSS errors are independent)."""
    wa, wb = 1 / max(old_sigma, 1e-3) ** 2, 1 / max(new_sigma, 1e-3) ** 2
    lat = (old_lat * wa + new_lat * wb) / (wa + wb)
    lon = (old_lon * wa + new_lon * wb) / (wa + wb)
    return lat, lon, 1 / math.sqrt(wa + wb)
