"""Exact truth of a scenario: every pothole's outline, depth, area and volume (by integration), severities.

truth.json::

    {"version": 1, "scenario": NAME, "origin": {"lat_deg", "lon_deg"}, "start_utc": ISO,
     "potholes": [{"id", "lat", "lon", "s_m", "t_m", "outline": [[lat, lon], ...], "depth_max_m",
                   "depth_mean_m", "area_m2", "volume_m3", "length_m", "width_m", "diameter_m",
                   "water_filled", "severity_fhwa", "severity_astm", "size_class"}],
     "distractors": [{"id", "kind", "lat", "lon", "s_m", "t_m", "length_m", "width_m", "height_m"}]}

Volume and area are integrated on a 2 mm grid over the bowl (the same function the sensors see; water is
ignored: the truth is the hole). width_m is the minimum plan dimension (FHWA), length_m the maximum,
diameter_m their mean (ASTM's average diameter).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from edge.severity import astm_severity, fhwa_severity
from tools.sim.geo import Anchor
from tools.sim.potholes import Pothole
from tools.sim.surface import Surface

GRID_M = 0.002
SIZE_CLASSES = ((0.0, 0.3, "small"), (0.3, 0.75, "medium"), (0.75, 99.0, "large"))


# the brief's accuracy goals hold for potholes at least this wide (mean plan diameter) and this deep
GOAL_DIAMETER_M = 0.30
GOAL_DEPTH_M = 0.025


def in_goal_class(diameter_m: float, depth_m: float) -> bool:
    return diameter_m >= GOAL_DIAMETER_M and depth_m >= GOAL_DEPTH_M


def size_class(diameter_m: float) -> str:
    for lo, hi, name in SIZE_CLASSES:
        if lo <= diameter_m < hi:
            return name
    return "large"


def plan_dimensions(outline: np.ndarray) -> tuple[float, float]:
    """(min, max) width of a polygon over 360 directions."""
    ang = np.linspace(0, np.pi, 360, endpoint=False)
    proj = outline @ np.stack([np.cos(ang), np.sin(ang)])
    ext = proj.max(axis=0) - proj.min(axis=0)
    return float(ext.min()), float(ext.max())


def integrate(p: Pothole, grid_m: float = GRID_M) -> tuple[float, float]:
    """(area m^2, volume m^3) of the bowl by summing grid cells (in rows, to bound memory)."""
    b = p.bound_m
    xs = np.arange(p.cx - b, p.cx + b, grid_m) + grid_m / 2
    ys = np.arange(p.cy - b, p.cy + b, grid_m) + grid_m / 2
    area = 0.0
    vol = 0.0
    for i in range(0, ys.size, 128):
        gx, gy = np.meshgrid(xs, ys[i : i + 128])
        d = p.depression(gx, gy)
        area += float(np.count_nonzero(d > 0)) * grid_m**2
        vol += float(d.sum()) * grid_m**2
    return area, vol


def pothole_truth(p: Pothole, anchor: Anchor) -> dict[str, Any]:
    ring = p.outline(96)
    w, length = plan_dimensions(p.outline(720))
    area, vol = integrate(p)
    lat, lon = anchor.to_latlon(p.cx, p.cy)
    olat, olon = anchor.to_latlon(ring[:, 0], ring[:, 1])
    dia = (w + length) / 2
    depth = p.spec.depth_m
    return {
        "id": p.spec.id,
        "lat": round(float(lat), 9),
        "lon": round(float(lon), 9),
        "s_m": p.spec.s_m,
        "t_m": p.spec.t_m,
        "outline": [[round(float(a), 9), round(float(o), 9)] for a, o in zip(olat, olon, strict=True)],
        "depth_max_m": round(depth, 6),
        "depth_mean_m": round(vol / area, 6),
        "area_m2": round(area, 6),
        "volume_m3": round(vol, 9),
        "length_m": round(length, 4),
        "width_m": round(w, 4),
        "diameter_m": round(dia, 4),
        "water_filled": p.spec.water_fill > 0,
        "severity_fhwa": fhwa_severity(depth, w),
        "severity_astm": astm_severity(depth, dia),
        "size_class": size_class(dia),
    }


def build(surface: Surface) -> dict[str, Any]:
    sc = surface.scenario
    anchor = Anchor(sc.origin_lat_deg, sc.origin_lon_deg)
    dis = []
    for d in surface.distractors:
        lat, lon = anchor.to_latlon(d.cx, d.cy)
        s = d.spec
        dis.append(
            {
                "id": s.id,
                "kind": s.kind,
                "lat": round(float(lat), 9),
                "lon": round(float(lon), 9),
                "s_m": s.s_m,
                "t_m": s.t_m,
                "length_m": s.length_m,
                "width_m": s.width_m,
                "height_m": s.height_m,
            }
        )
    return {
        "version": 1,
        "scenario": sc.name,
        "origin": {"lat_deg": sc.origin_lat_deg, "lon_deg": sc.origin_lon_deg},
        "start_utc": sc.start_utc,
        "potholes": [pothole_truth(p, anchor) for p in surface.potholes],
        "distractors": dis,
    }


def write(truth: dict[str, Any], path: Path) -> None:
    path.write_text(json.dumps(truth, indent=1, sort_keys=True) + "\n", encoding="utf-8")


def read(path: str | Path) -> dict[str, Any]:
    p = Path(path)
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as e:
        raise ValueError(f"{p}: cannot read truth: {e}") from None
    if not isinstance(data, dict) or not isinstance(data.get("potholes"), list):
        raise ValueError(f"{p}: not a truth file (needs a 'potholes' list)")
    data.setdefault("distractors", [])
    return data
