"""Pothole severity: the one place it is decided (the simulator's ground truth uses it too).

* FHWA LTPP Distress Identification Manual (FHWA-HRT-13-092), pothole: a bowl-shaped hole with a
  minimum plan dimension of 150 mm; severity by maximum depth: low < 25 mm <= moderate <= 50 mm < high.
* ASTM D6433 (PCI), potholes: a 3 x 3 matrix of maximum depth by average diameter (diameter < 750 mm).
  A pothole wider than 750 mm is rated by area: area / 0.5 m^2 equivalent potholes, medium severity
  when the depth is <= 25 mm and high when deeper.
* Agency intervention thresholds, e.g. UK councils' "40 mm deep and 200 (or 300) mm wide".

All inputs in metres. Values exactly on a boundary follow the manuals' wording as stated per function.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

FHWA_MIN_PLAN_DIM_M = 0.150
FHWA_LOW_BELOW_M = 0.025
FHWA_HIGH_ABOVE_M = 0.050

ASTM_MIN_DEPTH_M = 0.013  # 1/2 in
ASTM_DEPTH_EDGES_M = (0.025, 0.050)  # 1 in, 2 in: 13-25 | >25-50 | >50
ASTM_MIN_DIAMETER_M = 0.100  # 4 in
ASTM_DIAMETER_EDGES_M = (0.200, 0.450)  # 8 in, 18 in: 100-200 | >200-450 | >450-750
ASTM_MAX_DIAMETER_M = 0.750  # 30 in
ASTM_EQUIVALENT_AREA_M2 = 0.5  # 5.5 ft^2

# rows: depth class (13-25, >25-50, >50 mm); columns: diameter class (100-200, >200-450, >450-750 mm)
ASTM_MATRIX: tuple[tuple[str, str, str], ...] = (
    ("L", "L", "M"),
    ("L", "M", "H"),
    ("M", "M", "H"),
)


def _check(value: float, name: str) -> float:
    v = float(value)
    if not math.isfinite(v) or v < 0:
        raise ValueError(f"{name} must be a finite non-negative number of metres; got {value!r}")
    return v


def fhwa_severity(depth_max_m: float, min_plan_dim_m: float) -> str | None:
    """FHWA LTPP pothole severity: "low" (< 25 mm), "moderate" (25-50 mm), "high" (> 50 mm).

    None when it is not a pothole: minimum plan dimension below 150 mm, or no depth at all.
    """
    d = _check(depth_max_m, "depth_max_m")
    w = _check(min_plan_dim_m, "min_plan_dim_m")
    if w < FHWA_MIN_PLAN_DIM_M or d <= 0:
        return None
    if d < FHWA_LOW_BELOW_M:
        return "low"
    if d <= FHWA_HIGH_ABOVE_M:
        return "moderate"
    return "high"


def _astm_class(value: float, edges: tuple[float, float]) -> int:
    if value <= edges[0]:
        return 0
    if value <= edges[1]:
        return 1
    return 2


def astm_severity(depth_max_m: float, diameter_m: float) -> str | None:
    """ASTM D6433 pothole severity "L", "M" or "H".

    Below 13 mm deep or 100 mm across it is not rated (None). Up to 750 mm across: the depth-by-
    diameter matrix (upper edges inclusive). Wider than 750 mm: "M" up to 25 mm deep, "H" deeper
    (count it as :func:`astm_equivalent_count` potholes).
    """
    d = _check(depth_max_m, "depth_max_m")
    dia = _check(diameter_m, "diameter_m")
    if d < ASTM_MIN_DEPTH_M or dia < ASTM_MIN_DIAMETER_M:
        return None
    if dia > ASTM_MAX_DIAMETER_M:
        return "M" if d <= ASTM_DEPTH_EDGES_M[0] else "H"
    return ASTM_MATRIX[_astm_class(d, ASTM_DEPTH_EDGES_M)][_astm_class(dia, ASTM_DIAMETER_EDGES_M)]


def astm_equivalent_count(area_m2: float, diameter_m: float) -> float:
    """Number of potholes ASTM D6433 counts: 1, or area / 0.5 m^2 for a pothole wider than 750 mm."""
    a = _check(area_m2, "area_m2")
    dia = _check(diameter_m, "diameter_m")
    return a / ASTM_EQUIVALENT_AREA_M2 if dia > ASTM_MAX_DIAMETER_M else 1.0


@dataclass(frozen=True)
class AgencyThresholds:
    """An agency's intervention rule: act when the pothole is at least this deep AND this wide."""

    name: str = "UK 40 mm x 300 mm"
    min_depth_m: float = 0.040
    min_width_m: float = 0.300

    def __post_init__(self) -> None:
        _check(self.min_depth_m, "min_depth_m")
        _check(self.min_width_m, "min_width_m")


UK_40_200 = AgencyThresholds("UK 40 mm x 200 mm", 0.040, 0.200)
UK_40_300 = AgencyThresholds("UK 40 mm x 300 mm", 0.040, 0.300)


def agency_flag(depth_max_m: float, plan_dim_m: float, thresholds: AgencyThresholds = UK_40_300) -> bool:
    """True when the pothole meets the agency's intervention thresholds (both inclusive).

    ``plan_dim_m`` is the dimension the agency measures: for "40 mm deep and 300 mm in any horizontal
    direction" pass the largest plan dimension (the length); for a minimum-width rule, the width.
    """
    d = _check(depth_max_m, "depth_max_m")
    w = _check(plan_dim_m, "plan_dim_m")
    return d >= thresholds.min_depth_m and w >= thresholds.min_width_m
