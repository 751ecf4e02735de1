"""Pothole detection on the accumulated map, without any learned model, and the candidates it keeps.

On a window of the local map: the road under each cell from sliding plane fits (:mod:`.background`), the
height below it, then the 3D-profile chain of edge.geometry (seeds at local depth maxima, regions grown while
the depth exceeds the threshold, unobserved small gaps filled, maximum depth read robustly from the observed
cells only, area, volume S * sum(d), length, width, outline, severities) through ``measure_grid`` with the
flat plane of the residual. A region is a pothole when it is deep enough, not too narrow (joints, cracks), not
too long (ruts) and not a filled rectangle (drains); its coverage is the share of its cells actually observed
(a near rim hides part of the bowl at grazing incidence).

Candidates live in the odometry frame: a detection near an open candidate updates it (same id), a new one
opens a candidate. A candidate is provisional until the final pass (the vehicle has passed it) measures it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import cv2
import numpy as np

from edge.geometry.errors import GeometryError
from edge.geometry.grid import fill_nan_inplace
from edge.geometry.plane import Plane
from edge.geometry.profile import PotholeMeasurement, ProfileConfig, measure_grid
from edge.severity import astm_severity, fhwa_severity
from services.fusion_pipeline.background import BackgroundConfig, road_surface
from services.fusion_pipeline.floor import FloorConfig, extend_hidden, filled_volume, fit_floor, floor_depth
from services.fusion_pipeline.local_map import Window

FLAT = Plane(normal=np.array([0.0, 0.0, 1.0]), offset=0.0)


@dataclass(frozen=True)
class DetectConfig:
    min_depth_m: float = 0.012
    # recesses shallower than this are not reported: joints and noise on plain road read 10-15 mm (drain grates,
    # 22-25 mm, are told by their brightness, below); a water-filled pothole shows its water's surface, often
    # 15-22 mm down, so the floor stays below that: 22 mm lost 13 of 30 water-filled goal-class potholes, 15 mm 4
    report_depth_m: float = 0.015
    seed_depth_m: float = 0.010
    min_cells: int = 6
    min_width_m: float = 0.10  # joints and cracks are narrower
    max_length_m: float = 2.6  # ruts are longer
    max_fill: float = 0.93  # area / (length x width): a drain's grate is a filled rectangle
    min_coverage: float = 0.35
    depth_points: int = 20  # points behind the robust maximum depth
    fill_iterations: int = 4  # unobserved cells (shadowed behind a rim) filled from >= 3 neighbours, this deep
    rim_correction: bool = True
    # a hole lies below the road on every side: its depth under the lower envelope of the road around it (the
    # regions left out) over its depth under the sliding road fit; the foot of a speed hump (the fit lifted by
    # the hump) reads ~0
    min_below_low: float = 0.4
    fitted_floor: bool = True  # occlusion-aware depth and volume (:mod:`.floor`)
    # the grown regions without spurs thinner than 3 cells: on 1-6 points per cell the growth leaks along noise
    # paths into the flat road around (area +10 % on average, outlines with tails)
    open_regions: bool = True
    # a recess whose cells return brighter than the road around it by this factor (median cell intensities) is
    # metal: a drain grate or a cover (asphalt, bare or broken, returns like the road). None: no such test
    max_brightness: float | None = 1.6
    floor: FloorConfig = field(default_factory=FloorConfig)
    background: BackgroundConfig = field(default_factory=BackgroundConfig)


@dataclass
class Detection:
    m: PotholeMeasurement
    x: float  # odometry-frame centroid
    y: float
    outline: np.ndarray  # (K, 2) odometry frame
    coverage: float
    sigma_cell_m: float
    touches_edge: bool
    reason: str = ""  # why it was rejected ("" when accepted)


def detect(win: Window, cfg: DetectConfig) -> tuple[list[Detection], list[Detection]]:
    """(accepted, rejected) detections in a map window."""
    if np.count_nonzero(win.observed) < 50:
        return [], []
    bg, _inl = road_surface(win.mean, win.count, win.step, cfg.background)
    resid = win.mean - bg
    obs = win.observed & np.isfinite(resid)
    if np.count_nonzero(obs) < 50:
        return [], []
    pc = ProfileConfig(
        seed_depth_m=cfg.seed_depth_m,
        min_region_cells=cfg.min_cells,
        min_points_depth=cfg.depth_points,
        min_depth_threshold_m=0.003,
        open_regions=cfg.open_regions,
    )
    filled = np.ascontiguousarray(np.where(obs, resid, 0.0), dtype=np.float64)
    idx = fill_nan_inplace(filled, obs, cfg.fill_iterations, 3)
    known = obs.copy()
    known.reshape(-1)[idx] = True
    count = np.where(obs, win.count, 0)
    count.reshape(-1)[idx] = 1
    try:
        res = measure_grid(filled, known, step_m=win.step, x0=win.x0, y0=win.y0, count=count, plane=FLAT, config=pc)
    except GeometryError:
        return [], []
    acc: list[Detection] = []
    rej: list[Detection] = []
    m_rows, n_cols = obs.shape
    kernel = np.ones((3, 3), np.uint8)
    holes = regions_dilated(win.count.shape, [p.mask for p in res.potholes]) if res.potholes else None
    road_i = road_intensity(win, holes) if holes is not None else None
    low_road: list[np.ndarray] = []  # the road's lower envelope, computed when a region first needs it

    def low() -> np.ndarray:
        if not low_road:
            assert holes is not None  # there are regions
            low_road.append(lower_road(win, holes, bg, cfg))
        return low_road[0]

    for p in res.potholes:
        region = p.mask  # as grown (the coverage, the fill and the window-edge test are judged on it)
        fill = p.area_m2 / max(p.length_m * p.width_m, 1e-9)
        coverage = float(np.count_nonzero(region & obs)) / max(p.n_cells, 1)
        if cfg.fitted_floor:
            p = floor_measured(p, res.depth, obs, count, win.step, cfg.floor)
        if cfg.rim_correction:
            p = rim_corrected(p, res.depth, win.step, kernel)
        rows = np.flatnonzero(region.any(axis=1))
        cols = np.flatnonzero(region.any(axis=0))
        edge = rows[0] == 0 or cols[0] == 0 or rows[-1] == m_rows - 1 or cols[-1] == n_cols - 1
        d = Detection(
            p,
            float(p.centroid_xyz[0]),
            float(p.centroid_xyz[1]),
            p.outline_xyz[:, :2].copy(),
            coverage,
            res.sigma_cell_m,
            bool(edge),
        )
        if p.depth_max_m < cfg.min_depth_m:
            d.reason = f"depth {p.depth_max_m * 1000:.1f} mm < {cfg.min_depth_m * 1000:.0f} mm"
        elif p.depth_max_m < cfg.report_depth_m:
            d.reason = f"shallow {p.depth_max_m * 1000:.1f} mm < {cfg.report_depth_m * 1000:.0f} mm (a joint, noise)"
        elif (
            cfg.max_brightness is not None
            and road_i is not None
            and (bright := brightness(win, region & obs, road_i)) > cfg.max_brightness
        ):
            d.reason = f"bright {bright:.2f} x the road > {cfg.max_brightness:.2f} (metal: a drain grate or a cover)"
        elif p.width_m < cfg.min_width_m:
            d.reason = f"width {p.width_m:.2f} m < {cfg.min_width_m:.2f} m (joint or crack)"
        elif p.length_m > cfg.max_length_m:
            d.reason = f"length {p.length_m:.2f} m > {cfg.max_length_m:.2f} m (rut)"
        elif fill > cfg.max_fill and p.n_cells >= 30:
            d.reason = f"a filled rectangle (fill {fill:.2f}: a drain or a cover)"
        elif coverage < cfg.min_coverage:
            d.reason = f"coverage {coverage:.2f} < {cfg.min_coverage:.2f}"
        elif (below := below_lower_road(win, p.mask & obs, bg, low())) < cfg.min_below_low:
            d.reason = f"below-road {below:.2f} < {cfg.min_below_low:.2f} (not below the road around it: a hump's foot)"
        (rej if d.reason else acc).append(d)
    return acc, rej


def floor_measured(
    p: PotholeMeasurement, depth: np.ndarray, obs: np.ndarray, count: np.ndarray, step: float, cfg: FloorConfig
) -> PotholeMeasurement:
    """The region's depth, area and volume with its hidden part (:mod:`.floor`): the region extended into the
    unobserved cells inside the ellipse of its certain outline, the bowl profile fitted to its observed cells."""
    rows = np.flatnonzero(p.mask.any(axis=1))
    cols = np.flatnonzero(p.mask.any(axis=0))
    h, w = p.mask.shape
    mg = cfg.margin_cells
    sl = (
        slice(max(int(rows[0]) - mg, 0), min(int(rows[-1]) + 1 + mg, h)),
        slice(max(int(cols[0]) - mg, 0), min(int(cols[-1]) + 1 + mg, w)),
    )
    mk, dp, ob, ct = p.mask[sl], depth[sl], obs[sl], count[sl]
    ext = extend_hidden(mk, ob, cfg.max_growth) if cfg.extend_hidden else mk
    extra = ext & ~mk
    fit = fit_floor(ext, dp, ob, ct, cfg)
    dmax = floor_depth(p.depth_max_m, fit)
    vol = filled_volume(ext, np.where(extra, 0.0, dp), ob, fit, step)
    n_extra = int(np.count_nonzero(extra))
    area = p.area_m2 + n_extra * step * step
    mask = p.mask
    if n_extra:
        mask = p.mask.copy()
        mask[sl] = ext
    return replace(
        p,
        mask=mask,
        n_cells=p.n_cells + n_extra,
        area_m2=area,
        depth_max_m=dmax,
        volume_m3=vol,
        depth_mean_m=vol / area if area > 0 else 0.0,
        severity_fhwa=fhwa_severity(max(dmax, 0.0), p.width_m),
        severity_astm=astm_severity(max(dmax, 0.0), 0.5 * (p.length_m + p.width_m)),
    )


def regions_dilated(shape: tuple[int, ...], masks: list[np.ndarray]) -> np.ndarray:
    """The candidate regions and two cells around them: what the road's own statistics leave out."""
    holes = np.zeros(shape, bool)
    for m in masks:
        holes |= m
    return cv2.dilate(holes.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)


def road_intensity(win: Window, holes: np.ndarray) -> float | None:
    """Median return intensity of the window's observed road (``holes``, the dilated regions, left out); None
    when the sweeps carried no intensity."""
    v = win.intensity[win.observed & ~holes]
    v = v[np.isfinite(v)]
    if v.size < 20:
        return None
    med = float(np.median(v))
    return med if med > 0 else None


def brightness(win: Window, cells: np.ndarray, road_i: float) -> float:
    """The region's median cell intensity over the road's."""
    v = win.intensity[cells]
    v = v[np.isfinite(v)]
    return float(np.median(v)) / road_i if v.size else 1.0


LOW_ROAD = BackgroundConfig(box_m=2.6, passes=4, below_m=0.05, above_m=0.004)


def lower_road(win: Window, holes: np.ndarray, bg: np.ndarray, cfg: DetectConfig) -> np.ndarray:
    """The road's lower envelope under every cell: the sliding plane fits with ``holes`` (the candidate regions,
    dilated) left out and an inlier band that drops what stands above the fit (a hump, a kerb) rather than what
    lies below."""
    with np.errstate(invalid="ignore"):
        start = ~holes & (win.mean - bg <= LOW_ROAD.above_m)  # start from what lies under the road fit
    low, _ = road_surface(
        win.mean,
        np.where(holes, 0, win.count),
        win.step,
        replace(LOW_ROAD, box_m=cfg.background.box_m),
        init=start,
        sigma_band=False,
    )
    return low


def below_lower_road(win: Window, cells: np.ndarray, bg: np.ndarray, low: np.ndarray) -> float:
    """How deep the region lies under the road's lower envelope, as a share of its depth under the road fit
    (robust: the 80th percentile of each over the region's observed cells)."""
    z = win.mean[cells]
    d_fit = bg[cells] - z
    d_low = low[cells] - z
    ok = np.isfinite(d_fit) & np.isfinite(d_low)
    if np.count_nonzero(ok) < 3:
        return 1.0  # nothing to judge by: no verdict
    a = float(np.percentile(d_fit[ok], 80))
    return float(np.percentile(d_low[ok], 80)) / a if a > 1e-4 else 1.0


def rim_corrected(p: PotholeMeasurement, depth: np.ndarray, step: float, kernel: np.ndarray) -> PotholeMeasurement:
    """Area and volume with the cells the rim crosses: a cell straddling the rim holds a mean depth below the
    growing threshold, but part of it is the hole. Each ring cell (the region dilated by one cell, minus the
    region) counts for the share d_ring / d_inside (clipped to 0..1) of area, and its depth for volume; d_inside
    is the deepest neighbouring region cell. Without it a 0.5 m pothole on 5 cm cells loses ~20 % of its area."""
    mask = p.mask
    m8 = mask.astype(np.uint8)
    ring = cv2.dilate(m8, kernel).astype(bool) & ~mask
    d = np.nan_to_num(depth, nan=0.0)
    d_in = cv2.dilate(np.where(mask, d, 0.0).astype(np.float32), kernel).astype(np.float64)
    dr = np.clip(d[ring], 0.0, None)
    frac = np.clip(dr / np.maximum(d_in[ring], 1e-6), 0.0, 1.0)
    s2 = step * step
    area = p.area_m2 + float(frac.sum()) * s2
    vol = p.volume_m3 + float(dr.sum()) * s2
    grow = math.sqrt(area / max(p.area_m2, 1e-12))
    length, width = p.length_m * grow, p.width_m * grow
    return replace(
        p,
        area_m2=area,
        volume_m3=vol,
        depth_mean_m=vol / area if area > 0 else 0.0,
        length_m=length,
        width_m=width,
        severity_fhwa=fhwa_severity(max(p.depth_max_m, 0.0), width),
        severity_astm=astm_severity(max(p.depth_max_m, 0.0), 0.5 * (length + width)),
    )


@dataclass
class Candidate:
    track_id: int
    x: float
    y: float
    det: Detection
    status: str = "provisional"  # "provisional" until the final pass, then "final"
    published: int = 0
    box_support: int = 0  # detector boxes that confirmed it
    evidence_stamp_ns: int | None = None


class Candidates:
    """Open and finished candidates in the odometry frame, matched by distance."""

    def __init__(self, gate_m: float = 0.6, keep: int = 256) -> None:
        self.gate = gate_m
        self.keep = keep
        self.items: list[Candidate] = []
        self._next = 1

    def nearest(self, x: float, y: float, gate: float | None = None) -> Candidate | None:
        g = self.gate if gate is None else gate
        best, bd = None, g
        for c in self.items:
            dd = math.hypot(c.x - x, c.y - y)
            if dd < bd:
                best, bd = c, dd
        return best

    def upsert(self, det: Detection) -> Candidate:
        c = self.nearest(det.x, det.y)
        if c is None:
            c = Candidate(self._next, det.x, det.y, det)
            self._next += 1
            self.items.append(c)
            if len(self.items) > self.keep:
                self.items = self.items[-self.keep :]
        elif c.status != "final":
            c.x, c.y, c.det = det.x, det.y, det
        return c
