"""The 3D-profile method of Pan et al. (2024), end to end: cloud -> potholes.

1. PCA alignment to the X-Y plane (:mod:`~edge.geometry.pca`), or alignment to a known road plane.
2. Vectorisation into an M x N height grid (:mod:`~edge.geometry.grid`); M from the median-count rule.
3. RANSAC road plane with refits on its inliers (:mod:`~edge.geometry.plane`); depth = distance below it.
4. Seeds (local depth maxima deeper than ``seed_depth_m``) and 4-connected region growing while the
   depth exceeds the threshold (:mod:`~edge.geometry.region`).
5. Per region: volume = S * sum(d_k), area, robust maximum depth (:mod:`~edge.geometry.depth`), mean
   depth (volume / area), length and width (minimum-area rectangle), outline, convex-hull volume.

Frames: ``outline_xy``/``centroid_xy`` are in the aligned road frame (metres on the road plane; x along
the cloud's major axis, origin at the cloud centroid projected on the PCA plane); ``outline_xyz``,
``centroid_xyz`` and ``deepest_xyz`` are in the frame of the points given (on the fitted road plane,
except ``deepest_xyz`` which is at the measured depth). For :func:`measure_grid` "the frame given" is
the grid's own frame (x along rows i, y along columns j, z = height).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import cv2
import numpy as np

from edge.geometry.depth import max_depth_grid
from edge.geometry.errors import DegenerateCloudError, EmptyCloudError, GeometryError
from edge.geometry.grid import HeightGrid, fill_nan_inplace, vectorise
from edge.geometry.pca import Alignment, pca_align_checked, plane_align
from edge.geometry.plane import Plane, ransac_core
from edge.geometry.region import grow_regions, open_region, seeds_weighted
from edge.geometry.shape import (
    boundary_cells,
    grid_volume,
    hull_volume,
    lower_hull_candidates,
    min_area_rect,
    outline_polygon,
    region_area,
)
from edge.geometry.validate import as_points, check_spans_plane
from edge.severity import astm_severity, fhwa_severity


@dataclass(frozen=True)
class ProfileConfig:
    """Parameters of the 3D-profile chain (metres)."""

    grid_m: int | None = None  # rows M of the grid; None: largest M with median cell count >= min_median_count
    min_median_count: int = 3
    ransac_threshold_m: float = 0.010  # initial inlier band; refits tighten it to 3 sigma of the inliers
    ransac_min_threshold_m: float = 0.0005
    ransac_iterations: int = 200
    seed: int = 0  # RANSAC generator seed (deterministic results)
    depth_threshold_m: float | None = None  # region-growing stop; None: max(min_depth_threshold_m, 3 sigma_cell)
    min_depth_threshold_m: float = 0.001
    seed_depth_m: float = 0.010  # a local minimum deeper than this (and than 2 x threshold) seeds a pothole
    min_region_cells: int = 9
    min_points_depth: int = 400  # most points behind the robust maximum depth
    depth_noise_target_m: float = 0.0005  # points used: (3 sigma_point / target)^2, within [12, min_points_depth]
    fill_gaps: bool = True  # fill small unobserved gaps (>= 3 observed neighbours) before growing
    open_regions: bool = False  # drop each grown region's spurs thinner than 3 cells (region.open_region)


@dataclass
class PotholeMeasurement:
    depth_max_m: float
    depth_mean_m: float
    area_m2: float
    volume_m3: float  # grid integral S * sum(d_k)
    volume_hull_m3: float  # convex hull (Talha et al.) of the region's cell means and their plane projections
    length_m: float
    width_m: float
    outline_xy: np.ndarray  # (K, 2) aligned road frame
    outline_xyz: np.ndarray  # (K, 3) frame of the input, on the road plane
    centroid_xy: np.ndarray  # (2,) aligned road frame
    centroid_xyz: np.ndarray  # (3,) frame of the input, on the road plane
    deepest_xyz: np.ndarray  # (3,) frame of the input
    severity_fhwa: str | None
    severity_astm: str | None
    mask: np.ndarray  # (M, N) bool on the height grid
    n_cells: int
    observed_fraction: float  # share of the region's cells that held points (the rest were gap-filled)
    n_points: int  # points inside the region (cloud input) or their total count (grid input)

    def as_dict(self) -> dict[str, object]:
        return {
            "depth_max_m": self.depth_max_m,
            "depth_mean_m": self.depth_mean_m,
            "area_m2": self.area_m2,
            "volume_m3": self.volume_m3,
            "volume_hull_m3": self.volume_hull_m3,
            "length_m": self.length_m,
            "width_m": self.width_m,
            "severity_fhwa": self.severity_fhwa,
            "severity_astm": self.severity_astm,
            "centroid_xyz": [float(v) for v in self.centroid_xyz],
            "deepest_xyz": [float(v) for v in self.deepest_xyz],
            "observed_fraction": self.observed_fraction,
            "n_points": self.n_points,
            "outline_xyz": [[float(v) for v in p] for p in self.outline_xyz],
        }


@dataclass
class ProfileResult:
    potholes: list[PotholeMeasurement]
    plane: Plane  # road plane in the grid (aligned) frame
    depth: np.ndarray  # (M, N) depth below the plane, NaN where unknown (gap-filled cells included)
    step_m: float
    x0: float
    y0: float
    sigma_cell_m: float  # robust noise of the plane inliers, per cell
    threshold_m: float  # region-growing threshold used
    alignment: Alignment | None = None
    grid: HeightGrid | None = None
    reason: str = ""  # why there is no pothole, when there is none
    extra: dict[str, float] = field(default_factory=dict)


def local_noise_sigma(height: np.ndarray, observed: np.ndarray) -> float:
    """Robust per-cell noise from local roughness: MAD of (cell - 3 x 3 median of its neighbourhood).

    Independent of any plane (a linear slope has zero residual), so it serves when the plane is given.
    """
    obs = observed & np.isfinite(height)
    if obs.sum() < 9:
        return float("nan")
    base = float(np.median(height[obs]))
    h = np.where(obs, height - base, 0.0).astype(np.float32)
    med = cv2.medianBlur(h, 3).astype(np.float64)
    full = cv2.erode(obs.astype(np.uint8), np.ones((3, 3), np.uint8), borderType=cv2.BORDER_CONSTANT, borderValue=0)
    sel = full.astype(bool)
    if not sel.any():
        return float("nan")
    # the median of 9 noisy cells has its own noise: MAD(x - med9) ~ 1.08 MAD(x) for Gaussian noise
    return 1.4826 * float(np.median(np.abs(h[sel] - med[sel]))) / 1.08


def _median_observed(cnt: np.ndarray, obs: np.ndarray, n_obs: int) -> float:
    """``np.median(cnt[obs])`` for an integer grid that is 0 off ``obs`` (a histogram when small and >= 0)."""
    lo, hi = int(cnt.min()), int(cnt.max())
    if lo < 0 or hi > 1_000_000:
        return float(np.median(cnt[obs]))
    hist = np.bincount(cnt.reshape(-1), minlength=1)
    hist[0] -= cnt.size - n_obs  # the unobserved cells
    cum = np.cumsum(hist)
    a = int(np.searchsorted(cum, (n_obs - 1) // 2, side="right"))
    b = int(np.searchsorted(cum, n_obs // 2, side="right"))
    return 0.5 * (a + b)


def measure_grid(
    height: np.ndarray,
    observed: np.ndarray,
    *,
    step_m: float,
    x0: float = 0.0,
    y0: float = 0.0,
    count: np.ndarray | None = None,
    plane: Plane | None = None,
    config: ProfileConfig | None = None,
) -> ProfileResult:
    """Steps 3-5 on an already vectorised height grid.

    ``height`` (M, N): mean height per cell (z up, metres); ``observed``: cells actually seen (others are
    ignored, or gap-filled when small); ``count``: points per cell (weights; default 1 per observed cell);
    ``plane``: the road plane in the grid frame when known (skips RANSAC).
    """
    cfg = config or ProfileConfig()
    h = np.asarray(height, dtype=np.float64)
    obs = np.asarray(observed, dtype=bool)
    if h.ndim != 2:
        raise GeometryError(f"height grid must be 2-D (M, N); got shape {h.shape}")
    if obs.shape != h.shape:
        raise GeometryError(f"observed mask shape {obs.shape} differs from the height grid's {h.shape}")
    if not (np.isfinite(step_m) and step_m > 0):
        raise GeometryError(f"grid step must be a positive number of metres; got {step_m!r}")
    obs = obs & np.isfinite(h)
    if count is None:
        cnt = obs.astype(np.int64)
    else:
        cnt = np.where(obs, np.asarray(count), 0).astype(np.int64, copy=False)
    if cnt.shape != h.shape:
        raise GeometryError(f"count grid shape {cnt.shape} differs from the height grid's {h.shape}")
    n_obs = int(np.count_nonzero(obs))
    if n_obs < 3:
        raise EmptyCloudError(f"the height grid has {n_obs} observed cells; a road plane needs at least 3")
    m, n = h.shape
    xc = x0 + (np.arange(m) + 0.5) * step_m
    yc = y0 + (np.arange(n) + 0.5) * step_m
    if plane is None:
        if np.count_nonzero(obs.any(axis=1)) == 1 or np.count_nonzero(obs.any(axis=0)) == 1:
            raise DegenerateCloudError(
                f"the {n_obs} observed cells lie in one grid row or column: they span no road plane"
            )
        if not (np.isfinite(xc).all() and np.isfinite(yc).all()):
            raise GeometryError("ransac_plane got non-finite points")
        # the observed cells, in row-major order, as points (x, y, h) weighted by their counts; RANSAC
        # only looks at a few thousand of them, so only those are built
        flat = np.flatnonzero(obs)
        h_flat, c_flat = h.reshape(-1), cnt.reshape(-1)

        def take(idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            f = flat[idx]
            i, j = np.divmod(f, n)
            return np.column_stack([xc[i], yc[j], h_flat[f]]), c_flat[f].astype(np.float64)

        road, sigma, _thr = ransac_core(
            take,
            n_obs,
            threshold=cfg.ransac_threshold_m,
            rng=cfg.seed,
            iterations=cfg.ransac_iterations,
            min_threshold=cfg.ransac_min_threshold_m,
        )
    else:
        road = plane
        sigma = local_noise_sigma(h, obs)
    if not np.isfinite(sigma):
        sigma = 0.0
    if abs(road.normal[2]) < 1e-6:
        raise GeometryError("the road plane is vertical in the grid frame: the grid is not a height map")
    # depth = -signed distance of (x_i, y_j, h_ij) to the plane, NaN where unobserved
    nx, ny, nz = (float(v) for v in road.normal)
    with np.errstate(invalid="ignore", over="ignore"):
        depth = np.multiply(h, -nz)
        depth += (-(nx * xc + road.offset))[:, None]
        depth += (-(ny * yc))[None, :]
    np.copyto(depth, np.nan, where=~obs)
    # seed weights: the counts, and 1 for a gap-filled cell
    w_seed = cnt.astype(np.float64)
    if cfg.fill_gaps and n_obs < h.size:  # a fully observed grid has no gap to fill
        filled_idx = fill_nan_inplace(depth, obs, 2, 3)
        w_seed.reshape(-1)[filled_idx] = 1.0
    thr = cfg.depth_threshold_m if cfg.depth_threshold_m is not None else max(cfg.min_depth_threshold_m, 3 * sigma)
    seed_depth = max(cfg.seed_depth_m, 2.0 * thr)
    seeds = seeds_weighted(depth, w_seed, seed_depth=seed_depth)
    regions = grow_regions(depth, seeds, threshold=thr, min_cells=cfg.min_region_cells)
    sigma_point = sigma * float(np.sqrt(_median_observed(cnt, obs, n_obs)))
    n_depth = int(np.clip(np.ceil((3.0 * sigma_point / cfg.depth_noise_target_m) ** 2), 12, cfg.min_points_depth))
    potholes: list[PotholeMeasurement] = []
    for seed, mask in regions:
        if cfg.open_regions:
            mask = open_region(mask, seed)
            if np.count_nonzero(mask) < cfg.min_region_cells:
                continue
        potholes.append(_measure_region(n_depth, mask, depth, cnt, obs, road, step_m, x0, y0, xc, yc, cfg))
    reason = (
        ""
        if potholes
        else (
            f"no pothole: no cell deeper than {seed_depth * 1000:.1f} mm below the road plane "
            f"grows a region of >= {cfg.min_region_cells} cells"
        )
    )
    return ProfileResult(potholes, road, depth, step_m, x0, y0, sigma, thr, reason=reason)


def _measure_region(
    n_depth: int,
    mask: np.ndarray,
    depth: np.ndarray,
    cnt: np.ndarray,
    obs: np.ndarray,
    road: Plane,
    step: float,
    x0: float,
    y0: float,
    xc: np.ndarray,
    yc: np.ndarray,
    cfg: ProfileConfig,
) -> PotholeMeasurement:
    # work on the region's bounding box plus a margin of one cell (outside the region every per-region
    # measure sees zeros, so the crop changes nothing but the cost)
    m, n = mask.shape
    rows = np.flatnonzero(mask.any(axis=1))
    cols = np.flatnonzero(mask.any(axis=0))
    i0, i1 = max(int(rows[0]) - 1, 0), min(int(rows[-1]) + 2, m)
    j0, j1 = max(int(cols[0]) - 1, 0), min(int(cols[-1]) + 2, n)
    mk, dp, ct, ob = mask[i0:i1, j0:j1], depth[i0:i1, j0:j1], cnt[i0:i1, j0:j1], obs[i0:i1, j0:j1]
    area = region_area(mk, step)
    vol = grid_volume(dp, mk, step)
    seen = mk & ob
    dmax, (ci, cj) = max_depth_grid(dp, ct, seen, step, min_points=n_depth)
    if (seen & np.isfinite(dp)).any():
        ci, cj = ci + i0, cj + j0
    if not np.isfinite(dmax):
        dmax = float(np.nanmax(np.where(mk, dp, np.nan)))
    rect = min_area_rect(mk, x0, y0, step, origin_ij=(i0, j0))
    outline = outline_polygon(mk, x0, y0, step, origin_ij=(i0, j0))
    ri, rj = np.nonzero(mk)
    ri, rj = ri + i0, rj + j0
    cxy = np.array([xc[ri].mean(), yc[rj].mean()])
    bi, bj = np.nonzero(boundary_cells(mk))
    # the base (the boundary's projections, at z = 0) only needs the corners of its plan hull
    corner = cv2.convexHull(np.column_stack([bj, bi]).astype(np.int32), returnPoints=False).reshape(-1)
    bi, bj = bi[corner] + i0, bj[corner] + j0
    # only the cells that can be vertices of the hull (the rest lie inside it: same volume)
    hull_cells = lower_hull_candidates(mk, dp)
    if np.count_nonzero(hull_cells) < 3:
        hull_cells = mk
    hi, hj = np.nonzero(hull_cells)
    hi, hj = hi + i0, hj + j0
    vhull = hull_volume(
        np.column_stack([xc[hi], yc[hj]]),
        np.clip(depth[hi, hj], 0.0, None),
        base_xy=np.column_stack([xc[bi], yc[bj]]),
    )

    def on_plane(xy: np.ndarray) -> np.ndarray:
        return np.column_stack([xy, road.height_at(xy[:, 0], xy[:, 1])])

    deep_xy = np.array([[xc[ci], yc[cj]]])
    deepest = on_plane(deep_xy)[0] - dmax * road.normal
    n_cells = int(np.count_nonzero(mk))
    return PotholeMeasurement(
        depth_max_m=float(dmax),
        depth_mean_m=vol / area if area > 0 else 0.0,
        area_m2=area,
        volume_m3=vol,
        volume_hull_m3=vhull,
        length_m=rect.length,
        width_m=rect.width,
        outline_xy=outline,
        outline_xyz=on_plane(outline) if outline.size else np.zeros((0, 3)),
        centroid_xy=cxy,
        centroid_xyz=on_plane(cxy[None, :])[0],
        deepest_xyz=deepest,
        severity_fhwa=fhwa_severity(max(dmax, 0.0), rect.width),
        severity_astm=astm_severity(max(dmax, 0.0), 0.5 * (rect.length + rect.width)),
        mask=mask,
        n_cells=n_cells,
        observed_fraction=float(np.count_nonzero(seen)) / max(n_cells, 1),
        n_points=int(ct[mk].sum()),
    )


def measure_cloud(
    points: np.ndarray,
    *,
    up: np.ndarray | None = None,
    grid_m: int | None = None,
    colors: np.ndarray | None = None,
    road_plane: tuple[np.ndarray, float] | None = None,
    config: ProfileConfig | None = None,
) -> ProfileResult:
    """The whole 3D-profile chain on a cloud (N, 3) in metres (non-finite rows are dropped).

    ``up``: which way is up (input frame); default: towards the sensor at the input origin (see
    :func:`~edge.geometry.pca.pca_align`). ``road_plane``: a known road plane (normal, offset) in the
    input frame, ``normal . p + offset = 0`` with the normal up; then no PCA and no RANSAC (e.g. a
    cast scanned on a turntable, whose flat face is the road). ``grid_m`` overrides ``config.grid_m``.
    The hull volume uses the region's cell means (raw noisy points would inflate it). Raises a
    :class:`~edge.geometry.errors.GeometryError` (a ValueError) for empty, all-NaN, single-point or
    collinear clouds; a cloud with no pothole gives an empty ``potholes`` list and a ``reason``.
    """
    cfg = config or ProfileConfig()
    if grid_m is not None:
        cfg = replace(cfg, grid_m=grid_m)
    raw = np.asarray(points, dtype=np.float64)
    if raw.ndim != 2 or raw.shape[1] != 3:
        raise GeometryError(f"points must be an (N, 3) array of x, y, z; got shape {raw.shape}")
    finite = np.isfinite(raw).all(axis=1)
    pts = as_points(raw, min_points=3)
    col = None
    if colors is not None:
        col = np.asarray(colors)
        if col.shape != raw.shape:
            raise GeometryError(f"colors must be (N, 3) like the points {raw.shape}; got {col.shape}")
        col = col[finite]
    plane_in_aligned: Plane | None = None
    if road_plane is not None:
        check_spans_plane(pts)
        normal, offset = road_plane
        align = plane_align(pts, np.asarray(normal, dtype=np.float64), float(offset))
        plane_in_aligned = Plane(normal=np.array([0.0, 0.0, 1.0]), offset=0.0)
    else:
        align = pca_align_checked(pts, up=up)
    q = align.to_aligned(pts)
    if cfg.grid_m is not None and cfg.grid_m < 1:
        raise GeometryError(f"grid_m must be >= 1; got {cfg.grid_m}")
    grid, index = vectorise(q, m=cfg.grid_m, colors=col, min_median_count=cfg.min_median_count)
    res = measure_grid(
        grid.height,
        grid.observed,
        step_m=grid.step,
        x0=grid.x0,
        y0=grid.y0,
        count=grid.count,
        plane=plane_in_aligned,
        config=cfg,
    )
    res.alignment = align
    res.grid = grid
    idx_k = index[index >= 0]
    out: list[PotholeMeasurement] = []
    for p in res.potholes:
        n_in = int(np.count_nonzero(p.mask.reshape(-1)[idx_k]))
        out.append(
            replace(
                p,
                outline_xyz=align.to_input(p.outline_xyz) if p.outline_xyz.size else p.outline_xyz,
                centroid_xyz=align.to_input(p.centroid_xyz[None, :])[0],
                deepest_xyz=align.to_input(p.deepest_xyz[None, :])[0],
                n_points=n_in,
            )
        )
    res.potholes = out
    return res
