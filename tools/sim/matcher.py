"""The truth matcher: found potholes against the simulator's truth.

Found potholes (a JSON file): a list of objects, or {"potholes": [...]}, each with
``lat``, ``lon`` (degrees), ``depth_max_m``, ``area_m2``, ``volume_m3``, ``severity_fhwa`` ("low" /
"moderate" / "high" / null) and optionally ``outline`` ([[lat, lon], ...], at least 3 points) and ``id``.

Pairing: a found pothole is a candidate for a true one when its outline overlaps the true outline, its
position lies inside the true outline, or it is within ``gate_m`` (1 m) of the true centroid; among the
candidates one-to-one pairs are chosen by minimum total cost (distance - 2 * IoU, Hungarian). A found pothole
left unpaired within the gate of (or inside) an already paired true pothole is a duplicate; every other
unpaired one is a false positive (those on a distractor's footprint are also counted per distractor kind).
recall = matched / truth; precision = matched / found (duplicates and false positives lower it).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from scipy.optimize import linear_sum_assignment

from tools.sim.geo import Anchor
from tools.sim.truth import SIZE_CLASSES

GATE_M = 1.0
RASTER_M = 0.01
_BIG = 1e9


class FoundError(ValueError):
    """A found-potholes file that cannot be used (names the file and the item)."""


@dataclass
class Pair:
    truth_id: str
    size_class: str
    position_err_m: float
    depth_err_m: float | None
    depth_true_m: float
    area_err_pct: float | None
    volume_err_pct: float | None
    severity_agrees: bool | None
    iou: float | None
    found_index: int | None = None  # the paired item's index in the found list
    shape_iou: float | None = None  # IoU with the two outlines' centroids made to coincide (placement left out)


@dataclass
class MatchResult:
    truth: int
    found: int
    pairs: list[Pair] = field(default_factory=list)
    duplicates: int = 0
    false_positives: int = 0
    false_positives_by_kind: dict[str, int] = field(default_factory=dict)
    truth_by_class: dict[str, int] = field(default_factory=dict)


def read_found(path: str | Path) -> list[dict[str, Any]]:
    p = Path(path)
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as e:
        raise FoundError(f"{p}: cannot read found potholes: {e}") from None
    if isinstance(data, dict):
        data = data.get("potholes")
    if not isinstance(data, list):
        raise FoundError(f"{p}: expected a JSON list of potholes (or {{'potholes': [...]}})")
    for i, item in enumerate(data):
        if not isinstance(item, dict):
            raise FoundError(f"{p}: item {i}: expected an object")
        for key in ("lat", "lon"):
            if not isinstance(item.get(key), int | float) or not math.isfinite(item[key]):
                raise FoundError(f"{p}: item {i}: '{key}' must be a number of degrees")
        ol = item.get("outline")
        if ol is not None and (not isinstance(ol, list) or len(ol) < 3):
            raise FoundError(f"{p}: item {i}: 'outline' must be a list of at least 3 [lat, lon] points")
    return data


def _poly_enu(anchor: Anchor, latlon: list[list[float]]) -> np.ndarray:
    a = np.asarray(latlon, dtype=np.float64)
    e, n = anchor.to_enu(a[:, 0], a[:, 1])
    return np.stack([e, n], axis=1)


def _inside(poly: np.ndarray, x: float, y: float) -> bool:
    return cv2.pointPolygonTest(poly.astype(np.float32), (float(x), float(y)), False) >= 0


def iou(a: np.ndarray, b: np.ndarray) -> float:
    """Intersection over union of two polygons (rasterised at 1 cm)."""
    lo = np.minimum(a.min(axis=0), b.min(axis=0)) - RASTER_M
    hi = np.maximum(a.max(axis=0), b.max(axis=0)) + RASTER_M
    if np.any(np.maximum(a.min(axis=0), b.min(axis=0)) > np.minimum(a.max(axis=0), b.max(axis=0))):
        return 0.0
    w, h = (np.ceil((hi - lo) / RASTER_M).astype(int) + 1).tolist()
    ma = np.zeros((h, w), np.uint8)
    mb = np.zeros((h, w), np.uint8)
    cv2.fillPoly(ma, [np.rint((a - lo) / RASTER_M).astype(np.int32)], 1)
    cv2.fillPoly(mb, [np.rint((b - lo) / RASTER_M).astype(np.int32)], 1)
    inter = int(np.count_nonzero(ma & mb))
    union = int(np.count_nonzero(ma | mb))
    return inter / union if union else 0.0


def _centroid(poly: np.ndarray) -> np.ndarray:
    """Area centroid of a simple polygon (the vertex mean when it is degenerate)."""
    x, y = poly[:, 0], poly[:, 1]
    xn, yn = np.roll(x, -1), np.roll(y, -1)
    cr = x * yn - xn * y
    a = cr.sum() / 2.0
    if abs(a) < 1e-12:
        return np.asarray(poly.mean(axis=0), dtype=float)
    return np.array([((x + xn) * cr).sum() / (6.0 * a), ((y + yn) * cr).sum() / (6.0 * a)])


def shape_iou(found: np.ndarray, true: np.ndarray) -> float:
    """IoU of the outlines once their centroids coincide: the outline's size and shape without the placement
    error (GNSS). Pan et al.'s IoU is of this kind: their clouds were measured in the cloud's own frame."""
    return iou(found - _centroid(found) + _centroid(true), true)


def _pct(found: Any, true: float) -> float | None:
    if not isinstance(found, int | float) or true <= 0:
        return None
    return abs(float(found) - true) / true * 100.0


def match(truth: dict[str, Any], found: list[dict[str, Any]], gate_m: float = GATE_M) -> MatchResult:
    origin = truth.get("origin") or {}
    pots = truth["potholes"]
    if origin:
        anchor = Anchor(float(origin["lat_deg"]), float(origin["lon_deg"]))
    elif pots:
        anchor = Anchor(float(pots[0]["lat"]), float(pots[0]["lon"]))
    else:
        anchor = Anchor(0.0, 0.0)
    t_xy = [np.array(anchor.to_enu(p["lat"], p["lon"]), dtype=float) for p in pots]
    t_poly = [_poly_enu(anchor, p["outline"]) for p in pots]
    f_xy = [np.array(anchor.to_enu(f["lat"], f["lon"]), dtype=float) for f in found]
    f_poly = [_poly_enu(anchor, f["outline"]) if f.get("outline") else None for f in found]
    cost = np.full((len(found), len(pots)), _BIG)
    ious = np.zeros_like(cost)
    near = np.zeros(cost.shape, dtype=bool)
    for i in range(len(found)):
        for j in range(len(pots)):
            d = float(np.hypot(*(f_xy[i] - t_xy[j])))
            if d > gate_m + 3.0:
                continue
            fp = f_poly[i]
            ov = iou(fp, t_poly[j]) if fp is not None else 0.0
            inside = _inside(t_poly[j], *f_xy[i])
            ious[i, j] = ov
            if ov > 0 or inside or d <= gate_m:
                near[i, j] = True
                cost[i, j] = d - 2.0 * ov
    res = MatchResult(truth=len(pots), found=len(found))
    for p in pots:
        res.truth_by_class[p.get("size_class", "all")] = res.truth_by_class.get(p.get("size_class", "all"), 0) + 1
    rows, cols = linear_sum_assignment(cost) if cost.size else (np.array([], int), np.array([], int))
    paired_f: set[int] = set()
    paired_t: set[int] = set()
    for i, j in zip(rows.tolist(), cols.tolist(), strict=True):
        if cost[i, j] >= _BIG:
            continue
        paired_f.add(i)
        paired_t.add(j)
        f, p = found[i], pots[j]
        depth = f.get("depth_max_m")
        sev = f.get("severity_fhwa", "<absent>")
        res.pairs.append(
            Pair(
                truth_id=str(p["id"]),
                size_class=str(p.get("size_class", "all")),
                position_err_m=float(np.hypot(*(f_xy[i] - t_xy[j]))),
                depth_err_m=float(depth) - p["depth_max_m"] if isinstance(depth, int | float) else None,
                depth_true_m=float(p["depth_max_m"]),
                area_err_pct=_pct(f.get("area_m2"), p["area_m2"]),
                volume_err_pct=_pct(f.get("volume_m3"), p["volume_m3"]),
                severity_agrees=None if sev == "<absent>" else sev == p.get("severity_fhwa"),
                iou=float(ious[i, j]) if f_poly[i] is not None else None,
                found_index=i,
                shape_iou=shape_iou(fpoly, t_poly[j]) if (fpoly := f_poly[i]) is not None else None,
            )
        )
    for i in range(len(found)):
        if i in paired_f:
            continue
        if any(near[i, j] for j in paired_t):
            res.duplicates += 1
            continue
        res.false_positives += 1
        kind = _distractor_at(truth, anchor, f_xy[i])
        if kind:
            res.false_positives_by_kind[kind] = res.false_positives_by_kind.get(kind, 0) + 1
    return res


def _distractor_at(truth: dict[str, Any], anchor: Anchor, xy: np.ndarray) -> str | None:
    for d in truth.get("distractors", []):
        dx = np.array(anchor.to_enu(d["lat"], d["lon"]), dtype=float)
        reach = math.hypot(float(d.get("length_m", 0.6)), float(d.get("width_m", 0.6))) / 2 + 0.5
        if float(np.hypot(*(xy - dx))) <= reach:
            return str(d["kind"])
    return None


def wilson(k: int, n: int, z: float = 1.959964) -> list[float] | None:
    """The Wilson score interval [lo, hi] of k successes in n trials (95 %)."""
    if n <= 0:
        return None
    p = k / n
    den = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return [max(0.0, centre - half), min(1.0, centre + half)]


def _mean(values: list[float | None]) -> float | None:
    v = [x for x in values if x is not None]
    return float(np.mean(v)) if v else None


def summarise(results: list[MatchResult]) -> dict[str, Any]:
    """Pooled figures over one or more drives (the keys documented in docs/sim.md)."""
    truth = sum(r.truth for r in results)
    found = sum(r.found for r in results)
    pairs = [p for r in results for p in r.pairs]
    matched = len(pairs)
    by_kind: dict[str, int] = {}
    for r in results:
        for kind, count in r.false_positives_by_kind.items():
            by_kind[kind] = by_kind.get(kind, 0) + count
    per_class: dict[str, Any] = {}
    for _, _, name in SIZE_CLASSES:
        n = sum(r.truth_by_class.get(name, 0) for r in results)
        k = sum(1 for p in pairs if p.size_class == name)
        per_class[name] = {"truth": n, "matched": k, "recall": k / n if n else None, "recall_ci": wilson(k, n)}
    sev = [p.severity_agrees for p in pairs if p.severity_agrees is not None]
    return {
        "recall": matched / truth if truth else None,
        "precision": matched / found if found else None,
        "recall_ci": wilson(matched, truth),
        "precision_ci": wilson(matched, found),
        "recall_by_size": per_class,
        "depth_err_mm_mean": _mean([abs(p.depth_err_m) * 1000 if p.depth_err_m is not None else None for p in pairs]),
        "depth_err_pct_mean": _mean(
            [abs(p.depth_err_m) / p.depth_true_m * 100 if p.depth_err_m is not None else None for p in pairs]
        ),
        "area_err_pct_mean": _mean([p.area_err_pct for p in pairs]),
        "volume_err_pct_mean": _mean([p.volume_err_pct for p in pairs]),
        "severity_fhwa_agreement": sum(sev) / len(sev) if sev else None,
        "position_err_m_mean": _mean([p.position_err_m for p in pairs]),
        "iou_mean": _mean([p.iou for p in pairs]),
        "shape_iou_mean": _mean([p.shape_iou for p in pairs]),
        "duplicates": sum(r.duplicates for r in results),
        "matched": matched,
        "truth": truth,
        "found": found,
        "false_positives": sum(r.false_positives for r in results),
        "false_positives_by_kind": by_kind,
    }
