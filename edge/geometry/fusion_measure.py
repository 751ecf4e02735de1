"""The LiDAR-camera fusion measurements of Talha et al. (2023), as pure functions.

Projection of LiDAR points into the image (4 x 4 extrinsic, K, distortion; ``cv2.projectPoints``),
the points inside a detector box, k-means (k = 2) on elevation to split the road surface from the
pothole, clustering in X-Y to keep only the pothole's own points, then depth = z_surface_mean - z
(its maximum read robustly, see :mod:`~edge.geometry.depth`), area and volume by the convex hull.
A grid-integral volume of the same points is given beside the hull volume: they disagree (the hull
fills every concavity), and the difference is part of the measurement.

Points passed to :func:`measure_box_points` are in a road-aligned frame with z up (the vehicle frame
or the odometry frame), metres.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from edge.geometry.depth import max_depth_points
from edge.geometry.errors import GeometryError
from edge.geometry.grid import fill_gaps, vectorise
from edge.geometry.plane import fit_plane_lstsq
from edge.geometry.shape import grid_volume, hull_area, hull_volume, min_area_rect_points
from edge.geometry.validate import as_points
from edge.severity import astm_severity, fhwa_severity


def project_points(
    points: np.ndarray, T_cam_from_lidar: np.ndarray, K: np.ndarray, dist: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Pixel coordinates (N, 2) of LiDAR points and a mask of those in front of the camera (z_cam > 0).

    ``T_cam_from_lidar``: 4 x 4 homogeneous transform taking LiDAR coordinates to camera coordinates
    (OpenCV camera: x right, y down, z forward). Points behind the camera get NaN pixels.
    """
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise GeometryError(f"points must be (N, 3); got shape {p.shape}")
    T = np.asarray(T_cam_from_lidar, dtype=np.float64)
    if T.shape != (4, 4) or not np.isfinite(T).all():
        raise GeometryError(f"extrinsic must be a finite 4 x 4 matrix; got shape {T.shape}")
    Km = np.asarray(K, dtype=np.float64)
    if Km.shape != (3, 3) or not np.isfinite(Km).all():
        raise GeometryError(f"camera matrix K must be a finite 3 x 3 matrix; got shape {Km.shape}")
    d = np.zeros(5) if dist is None else np.asarray(dist, dtype=np.float64).reshape(-1)
    if d.size not in (4, 5, 8, 12, 14):
        raise GeometryError(f"distortion must have 4, 5, 8, 12 or 14 coefficients; got {d.size}")
    R, t = T[:3, :3], T[:3, 3]
    cam = p @ R.T + t
    front = np.isfinite(cam).all(axis=1) & (cam[:, 2] > 1e-6)
    uv = np.full((p.shape[0], 2), np.nan)
    if front.any():
        rvec, _ = cv2.Rodrigues(R)
        proj, _ = cv2.projectPoints(p[front].reshape(-1, 1, 3), rvec, t.reshape(3, 1), Km, d)
        uv[front] = proj.reshape(-1, 2)
    return uv, front


def points_in_box(uv: np.ndarray, front: np.ndarray, box: tuple[float, float, float, float]) -> np.ndarray:
    """Mask of projected points inside the pixel box (x0, y0, x1, y1), in front of the camera."""
    x0, y0, x1, y1 = (float(v) for v in box)
    if not (x1 > x0 and y1 > y0):
        raise GeometryError(f"box must be (x0, y0, x1, y1) with x1 > x0 and y1 > y0; got {box}")
    u, v = uv[:, 0], uv[:, 1]
    with np.errstate(invalid="ignore"):
        return np.asarray(front & (u >= x0) & (u < x1) & (v >= y0) & (v < y1))


def kmeans_1d(values: np.ndarray, k: int = 2, *, iterations: int = 50) -> tuple[np.ndarray, np.ndarray]:
    """Deterministic Lloyd k-means on scalars (centres start at evenly spaced quantiles).

    Returns (labels, centres), the centres ascending.
    """
    v = np.asarray(values, dtype=np.float64).reshape(-1)
    if v.size < k:
        raise GeometryError(f"k-means with k={k} needs at least {k} values; got {v.size}")
    centres = np.quantile(v, (np.arange(k) + 0.5) / k)
    labels = np.zeros(v.size, dtype=np.int64)
    for _ in range(iterations):
        labels = np.argmin(np.abs(v[:, None] - centres[None, :]), axis=1)
        new = np.array([v[labels == c].mean() if np.any(labels == c) else centres[c] for c in range(k)])
        if np.allclose(new, centres, rtol=0, atol=1e-12):
            break
        centres = new
    order = np.argsort(centres)
    remap = np.empty(k, dtype=np.int64)
    remap[order] = np.arange(k)
    return remap[labels], centres[order]


def largest_xy_cluster(xy: np.ndarray, eps: float) -> np.ndarray:
    """Mask of the largest group of points chained by X-Y gaps <= ``eps`` (single linkage)."""
    p = np.asarray(xy, dtype=np.float64)
    n = p.shape[0]
    if n == 0:
        return np.zeros(0, dtype=bool)
    pairs = cKDTree(p).query_pairs(eps, output_type="ndarray")
    graph = coo_matrix((np.ones(pairs.shape[0]), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    _, labels = connected_components(graph, directed=False)
    return np.asarray(labels == np.argmax(np.bincount(labels)))


@dataclass
class FusionMeasurement:
    depth_max_m: float  # robust max of z_surface - z
    depth_mean_m: float  # mean of z_surface - z over the pothole points
    area_m2: float  # 2-D convex hull of the pothole points
    volume_hull_m3: float  # 3-D convex hull of the pothole points and their projections on the surface
    volume_grid_m3: float  # S * sum(d_k) of the same points binned into a grid
    length_m: float
    width_m: float
    surface_z_m: float  # mean elevation of the surface cluster
    n_surface: int
    n_pothole: int
    centroid_xy: np.ndarray  # (2,)
    pothole_mask: np.ndarray  # bool over the points given
    severity_fhwa: str | None
    severity_astm: str | None


def measure_box_points(
    points: np.ndarray,
    *,
    min_separation_m: float = 0.010,
    cluster_eps_m: float | None = None,
    min_pothole_points: int = 5,
    surface: str = "mean",
) -> FusionMeasurement | None:
    """Talha et al. on the points (N, 3; z up) that fell inside one detector box.

    Returns None - "no pothole" - when the two elevation clusters are less than ``min_separation_m``
    apart or the pothole cluster keeps fewer than ``min_pothole_points`` points. ``surface``: "mean"
    (Talha: z_surface_mean - z) or "plane" (distance below a plane fitted to the surface cluster,
    for a cambered or sloping road). ``cluster_eps_m``: X-Y linkage distance (default: 3 x the median
    nearest-neighbour spacing).
    """
    p = as_points(points, min_points=3)
    if surface not in ("mean", "plane"):
        raise GeometryError(f"surface must be 'mean' or 'plane'; got {surface!r}")
    labels, centres = kmeans_1d(p[:, 2], 2)
    if centres[1] - centres[0] < min_separation_m:
        return None
    surf, pit = p[labels == 1], p[labels == 0]
    if pit.shape[0] < min_pothole_points:
        return None
    if cluster_eps_m is None:
        if pit.shape[0] >= 2:
            nn, _ = cKDTree(pit[:, :2]).query(pit[:, :2], k=2)
            cluster_eps_m = 3.0 * float(np.median(nn[:, 1]))
        else:
            cluster_eps_m = 0.0
    keep = largest_xy_cluster(pit[:, :2], max(cluster_eps_m, 1e-9))
    pit = pit[keep]
    if pit.shape[0] < min_pothole_points:
        return None
    z_surf = float(surf[:, 2].mean())
    if surface == "plane" and surf.shape[0] >= 3:
        pl = fit_plane_lstsq(surf)
        d = -pl.signed_distance(pit)
    else:
        d = z_surf - pit[:, 2]
    d = np.clip(d, 0.0, None)
    dmax, _ = max_depth_points(pit[:, :2], d)
    area = hull_area(pit[:, :2])
    vhull = hull_volume(pit[:, :2], d)
    vgrid = _grid_volume_points(pit[:, :2], d)
    rect = min_area_rect_points(pit[:, :2])
    mask = np.zeros(p.shape[0], dtype=bool)
    idx = np.nonzero(labels == 0)[0][keep]
    mask[idx] = True
    return FusionMeasurement(
        depth_max_m=float(dmax),
        depth_mean_m=float(d.mean()),
        area_m2=area,
        volume_hull_m3=vhull,
        volume_grid_m3=vgrid,
        length_m=rect.length,
        width_m=rect.width,
        surface_z_m=z_surf,
        n_surface=int(surf.shape[0]),
        n_pothole=int(pit.shape[0]),
        centroid_xy=pit[:, :2].mean(axis=0),
        pothole_mask=mask,
        severity_fhwa=fhwa_severity(max(float(dmax), 0.0), rect.width),
        severity_astm=astm_severity(max(float(dmax), 0.0), 0.5 * (rect.length + rect.width)),
    )


def _grid_volume_points(xy: np.ndarray, d: np.ndarray) -> float:
    """S * sum(d_k) over the cells of a grid (median >= 3 points per cell) of the pothole points."""
    if xy.shape[0] < 3 or np.ptp(xy[:, 0]) == 0:
        return 0.0
    grid, _ = vectorise(np.column_stack([xy, d]), reject_sigma=1e9)
    filled, _ = fill_gaps(grid.height, grid.observed)
    return grid_volume(filled, np.isfinite(filled), grid.step)
