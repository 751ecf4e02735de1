"""Occlusion-aware depth and volume of a detected region: a bowl profile fitted to the cells actually seen.

At grazing incidence the near rim hides part of the bowl (the floor just behind it), so some of a region's cells
hold no point; before this they were filled from their neighbours (rim depths: too shallow) and the maximum depth
was read from whatever was seen (the far wall, when the floor is hidden). Here the region's depth is modelled as
a function of the distance to its outline: with t = distance / the largest distance in the region (0 on the
outline, 1 at the innermost cell), d(t) = D * (1 - (1 - t)^p): steep walls that flatten into a floor of depth D.
The exponent p is chosen from a small set and D fitted by weighted least squares (weights: the points per cell,
capped) over the OBSERVED cells only. Then

* volume: observed cells count with their own depth, unobserved cells with the deeper of the fitted profile and
  the neighbour gap-fill (a hidden floor is never shallower than the wall that hides it);
* depth: the robust maximum of the observed cells (:func:`edge.geometry.depth.max_depth_grid`), raised to the
  ``floor_percentile`` of the observed floor cells (t >= ``floor_t``, >= ``floor_points`` points each) when that
  is deeper: the robust maximum's window straddles wall cells when the floor is only partly seen.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

EXPONENTS = (1.0, 1.5, 2.0, 3.0, 4.0, 6.0, 8.0)


@dataclass(frozen=True)
class FloorConfig:
    floor_t: float = 0.4  # the floor: cells at least this far in (share of the largest distance to the outline)
    floor_percentile: float = 75.0
    floor_points: int = 2  # points a floor cell needs
    min_floor_cells: int = 3
    weight_cap: int = 6
    min_cells: int = 6  # observed cells needed for a fit
    extend_hidden: bool = True  # the region grown into the unobserved cells inside its certain outline's ellipse
    max_growth: float = 0.6  # ... by at most this share of its cells
    margin_cells: int = 8  # how far around the region's box the extension may reach


@dataclass(frozen=True)
class FloorFit:
    depth_m: float  # the fitted floor depth D
    exponent: float
    floor_seen: float  # share of the floor cells observed
    floor_depth_m: float  # the floor_percentile of the observed floor cells (NaN when too few)
    model: np.ndarray  # (M, N) fitted depth over the region (0 outside)
    rms_m: float  # weighted residual of the fit


def extend_hidden(mask: np.ndarray, observed: np.ndarray, max_growth: float = 0.6) -> np.ndarray:
    """The region with the unobserved cells inside the ellipse fitted to its CERTAIN outline: the boundary cells
    that border an observed cell outside the region (where the road was seen, the edge is known; where the region
    borders unobserved cells it stopped only because the gap-fill did). The region unchanged when fewer than 8
    such cells, or the ellipse would grow the region by more than ``max_growth``."""
    m8 = mask.astype(np.uint8)
    k4 = np.array([[0, 1, 0], [1, 1, 1], [0, 1, 0]], np.uint8)
    inner = cv2.erode(m8, k4, borderType=cv2.BORDER_CONSTANT, borderValue=0).astype(bool)
    boundary = mask & ~inner
    seen_out = (observed & ~mask).astype(np.uint8)
    certain = boundary & cv2.dilate(seen_out, k4).astype(bool)
    ci, cj = np.nonzero(certain)
    if ci.size < 8:
        return mask
    try:
        (cx, cy), (a, b), ang = cv2.fitEllipse(np.column_stack([cj, ci]).astype(np.float32))
    except cv2.error:
        return mask
    if not (np.isfinite(a) and np.isfinite(b)) or a <= 0 or b <= 0:
        return mask
    ell = np.zeros(m8.shape, np.uint8)
    # the ellipse through the boundary cells' centres: half a cell more each way holds the cells themselves
    cv2.ellipse(ell, ((cx, cy), (a + 1.0, b + 1.0), ang), 1, -1)
    extra = ell.astype(bool) & ~mask & ~observed
    if np.count_nonzero(extra) > max_growth * np.count_nonzero(mask):
        return mask
    grown = mask | extra
    n, lab = cv2.connectedComponents(grown.astype(np.uint8), connectivity=4)
    if n > 2:  # keep what is connected to the region
        keep = np.unique(lab[mask])
        grown = np.isin(lab, keep[keep > 0])
    return grown


def fit_floor(
    mask: np.ndarray, depth: np.ndarray, observed: np.ndarray, count: np.ndarray, cfg: FloorConfig | None = None
) -> FloorFit | None:
    """The bowl profile of a region (boolean ``mask``) from its observed cells' depths (metres, down positive);
    None when too few cells were seen or the region has no interior."""
    c = cfg or FloorConfig()
    m8 = np.pad(mask.astype(np.uint8), 1)
    dist = cv2.distanceTransform(m8, cv2.DIST_L2, 5)[1:-1, 1:-1].astype(np.float64)
    dmax = float(dist.max()) if dist.size else 0.0
    if dmax <= 0:
        return None
    t = np.where(mask, dist / dmax, 0.0)
    seen = mask & observed & np.isfinite(depth)
    if np.count_nonzero(seen) < c.min_cells:
        return None
    ts, ds = t[seen], depth[seen]
    w = np.minimum(np.maximum(count[seen], 1), c.weight_cap).astype(np.float64)
    best: tuple[float, float, float] | None = None  # (sse, p, D)
    for p in EXPONENTS:
        g = 1.0 - (1.0 - ts) ** p
        den = float(np.sum(w * g * g))
        if den <= 0:
            continue
        d_fit = float(np.sum(w * g * ds)) / den
        sse = float(np.sum(w * (ds - d_fit * g) ** 2))
        if best is None or sse < best[0]:
            best = (sse, p, d_fit)
    if best is None:
        return None
    sse, p, d_fit = best
    floor = mask & (t >= c.floor_t)
    n_floor = int(np.count_nonzero(floor))
    floor_seen = float(np.count_nonzero(floor & seen)) / n_floor if n_floor else 1.0
    good = floor & seen & (count >= c.floor_points)
    floor_d = (
        float(np.percentile(depth[good], c.floor_percentile))
        if np.count_nonzero(good) >= c.min_floor_cells
        else float("nan")
    )
    model = np.where(mask, d_fit * (1.0 - (1.0 - t) ** p), 0.0)
    return FloorFit(d_fit, p, floor_seen, floor_d, model, float(np.sqrt(sse / max(float(w.sum()), 1e-12))))


def floor_depth(measured_m: float, fit: FloorFit | None) -> float:
    """The region's maximum depth: the measured robust maximum, or the observed floor's percentile if deeper."""
    if fit is None or not np.isfinite(fit.floor_depth_m):
        return measured_m
    if not np.isfinite(measured_m):
        return fit.floor_depth_m
    return max(measured_m, fit.floor_depth_m)


def filled_volume(
    mask: np.ndarray, depth: np.ndarray, observed: np.ndarray, fit: FloorFit | None, step: float
) -> float:
    """S * sum(d) over the region: observed cells with their depth, unobserved ones with the deeper of the fitted
    profile and their given (gap-filled) depth."""
    seen = mask & observed & np.isfinite(depth)
    hidden = mask & ~seen
    vol = float(np.clip(depth[seen], 0.0, None).sum())
    given = np.clip(np.nan_to_num(depth[hidden], nan=0.0), 0.0, None)
    vol += float((np.maximum(given, fit.model[hidden]) if fit is not None else given).sum())
    return vol * step * step
