"""Plan shape and volume of a pothole region: area, grid volume, minimum-area rectangle, outline,
mask IoU, convex-hull area and volume, and a triangulated-surface volume for cross-checks.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.spatial import ConvexHull, Delaunay, QhullError

from edge.geometry.errors import GeometryError


def boundary_cells(mask: np.ndarray) -> np.ndarray:
    """Mask of the cells of ``mask`` with a 4-neighbour outside it (or on the grid's edge)."""
    m = mask.astype(np.uint8)
    er = cv2.erode(
        m, np.array([[0, 1, 0], [1, 1, 1], [0, 1, 0]], np.uint8), borderType=cv2.BORDER_CONSTANT, borderValue=0
    )
    return np.asarray(mask & (er == 0))


def region_area(mask: np.ndarray, step: float) -> float:
    """Plan area of a cell mask: cells x step^2."""
    return float(np.count_nonzero(mask)) * step * step


def grid_volume(depth: np.ndarray, mask: np.ndarray, step: float) -> float:
    """Pan et al.: V = S * sum(d_k) over the region's cells (S = cell area; negative depths count 0)."""
    d = np.where(mask & np.isfinite(depth), depth, 0.0)
    return float(np.clip(d, 0.0, None).sum()) * step * step


def cell_to_xy(ij: np.ndarray, x0: float, y0: float, step: float) -> np.ndarray:
    """Grid (i, j) coordinates (fractional allowed; integer = cell corner) to aligned x, y."""
    ij = np.asarray(ij, dtype=np.float64)
    return np.column_stack([x0 + ij[:, 0] * step, y0 + ij[:, 1] * step])


@dataclass(frozen=True)
class Rect:
    length: float  # longer side
    width: float  # shorter side
    angle_deg: float  # direction of the long side, degrees from the aligned x axis, in [0, 180)
    centre: tuple[float, float]
    corners: np.ndarray  # (4, 2)


def min_area_rect_points(xy: np.ndarray) -> Rect:
    """Minimum-area rectangle of points (OpenCV's rotating calipers)."""
    pts = np.asarray(xy, dtype=np.float64)
    if pts.shape[0] == 0:
        raise GeometryError("min_area_rect needs at least one point")
    origin = pts.mean(axis=0)
    rect = cv2.minAreaRect((pts - origin).astype(np.float32))
    (cx, cy), (w, h), ang = rect
    corners = cv2.boxPoints(rect).astype(np.float64) + origin
    if w >= h:
        length, width, a = float(w), float(h), float(ang)
    else:
        length, width, a = float(h), float(w), float(ang) + 90.0
    return Rect(length, width, a % 180.0, (float(cx + origin[0]), float(cy + origin[1])), corners)


def min_area_rect(mask: np.ndarray, x0: float, y0: float, step: float, *, origin_ij: tuple[int, int] = (0, 0)) -> Rect:
    """Minimum-area rectangle of the union of a mask's cells (the corners of every region cell).

    ``origin_ij``: the grid cell of ``mask[0, 0]`` when ``mask`` is a crop of the grid (keep a margin
    of one empty cell, or the grid's edge, around the region so its boundary is the same).
    """
    if not np.any(mask):
        raise GeometryError("min_area_rect of an empty mask")
    # the corners of the boundary cells span the same rectangle as those of all cells
    er = cv2.erode(mask.astype(np.uint8), np.ones((3, 3), np.uint8), borderType=cv2.BORDER_CONSTANT, borderValue=0)
    bi, bj = np.nonzero(mask & (er == 0))
    bi, bj = bi + origin_ij[0], bj + origin_ij[1]
    corners = np.concatenate([np.column_stack([bi + di, bj + dj]) for di in (0, 1) for dj in (0, 1)], axis=0)
    return min_area_rect_points(cell_to_xy(corners, x0, y0, step))


def outline_polygon(
    mask: np.ndarray, x0: float, y0: float, step: float, *, origin_ij: tuple[int, int] = (0, 0)
) -> np.ndarray:
    """Outline (K, 2) of the largest connected part of a mask, through its boundary cells' centres.

    Aligned x, y; counter-clockwise when x is right and y is up. A single cell gives one point.
    ``origin_ij``: as for :func:`min_area_rect`.
    """
    m = np.ascontiguousarray(mask.astype(np.uint8))
    if not m.any():
        return np.zeros((0, 2))
    contours, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    c = max(contours, key=lambda q: (cv2.contourArea(q), len(q))).reshape(-1, 2)
    c = c.astype(np.int64) + np.array([origin_ij[1], origin_ij[0]], dtype=np.int64)
    ij = np.column_stack([c[:, 1], c[:, 0]]).astype(np.float64) + 0.5  # OpenCV (col, row) -> (i, j) centres
    poly = cell_to_xy(ij, x0, y0, step)
    if poly.shape[0] >= 3 and _signed_area(poly) < 0:
        poly = poly[::-1]
    return poly


def _signed_area(poly: np.ndarray) -> float:
    x, y = poly[:, 0], poly[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


def polygon_area(poly: np.ndarray) -> float:
    """Shoelace area of a simple polygon (K, 2)."""
    p = np.asarray(poly, dtype=np.float64)
    return abs(_signed_area(p)) if p.shape[0] >= 3 else 0.0


def mask_iou(a: np.ndarray, b: np.ndarray) -> float:
    """Intersection over union of two boolean masks of the same shape (1.0 when both are empty)."""
    a = np.asarray(a, dtype=bool)
    b = np.asarray(b, dtype=bool)
    if a.shape != b.shape:
        raise GeometryError(f"mask_iou needs masks of one shape; got {a.shape} and {b.shape}")
    union = int(np.count_nonzero(a | b))
    if union == 0:
        return 1.0
    return int(np.count_nonzero(a & b)) / union


def hull_area(xy: np.ndarray) -> float:
    """Area of the 2-D convex hull of points (0 when they are fewer than 3 or collinear)."""
    p = np.asarray(xy, dtype=np.float64)
    if p.shape[0] < 3:
        return 0.0
    try:
        return float(ConvexHull(p).volume)  # 2-D "volume" is the area
    except QhullError:
        return 0.0


_HULL_PAIRS = (
    (1, 0),
    (0, 1),
    (1, 1),
    (1, -1),
    (2, 1),
    (1, 2),
    (2, -1),
    (1, -2),
    (3, 1),
    (1, 3),
    (3, -1),
    (1, -3),
    (2, 0),
    (0, 2),
    (3, 2),
    (2, 3),
    (3, -2),
    (2, -3),
)


def lower_hull_candidates(mask: np.ndarray, depth: np.ndarray) -> np.ndarray:
    """Cells of ``mask`` whose point (x, y, -d) can be a vertex of the :func:`hull_volume` hull, when the
    base is the mask's boundary cells.

    A cell whose clipped depth is at most the mean of two mask cells symmetric about it (a row, column,
    diagonal or knight's-move pair, up to 3 cells away) lies, with the cell's projection on the road
    plane (inside the boundary's hull), in the hull of other points: it is no vertex, and dropping it
    leaves the hull - and its volume - as it is.
    """
    mk = np.asarray(mask, dtype=bool)
    m, n = mk.shape
    r = max(max(abs(a), abs(b)) for a, b in _HULL_PAIRS)
    # clipped depth, -inf off the mask (and in the margin): a pair with a cell off the mask sums to -inf
    pd = np.full((m + 2 * r, n + 2 * r), -np.inf)
    inner = pd[r : r + m, r : r + n]
    np.copyto(inner, np.clip(np.asarray(depth, dtype=np.float64), 0.0, None), where=mk)
    twice = 2.0 * inner
    keep = mk.copy()
    pair_sum = np.empty((m, n))
    for di, dj in _HULL_PAIRS:
        np.add(pd[r - di : r - di + m, r - dj : r - dj + n], pd[r + di : r + di + m, r + dj : r + dj + n], out=pair_sum)
        keep &= ~(twice <= pair_sum)  # (NaN-safe: a NaN depth never drops a cell)
    return keep


def hull_volume(xy: np.ndarray, depth: np.ndarray, base_xy: np.ndarray | None = None) -> float:
    """Talha et al.: volume of the convex hull of the pothole points (x, y, -d) and their projections
    onto the road plane (x, y, 0). Exact for a pothole whose depth is a concave function of (x, y)
    (bowl, cone, cylinder); larger than the true volume otherwise. ``base_xy``: the points whose
    projections span the base (default all; the boundary suffices and is much faster)."""
    p = np.asarray(xy, dtype=np.float64)
    d = np.clip(np.asarray(depth, dtype=np.float64), 0.0, None)
    if p.shape[0] < 3:
        return 0.0
    b = p if base_xy is None else np.asarray(base_xy, dtype=np.float64)
    pts = np.vstack([np.column_stack([p, -d]), np.column_stack([b, np.zeros(b.shape[0])])])
    try:
        return float(ConvexHull(pts).volume)
    except QhullError:
        return 0.0


def triangulated_volume(
    xy: np.ndarray, depth: np.ndarray, keep: Callable[[np.ndarray], np.ndarray] | None = None
) -> tuple[float, float]:
    """Integral of depth over a Delaunay triangulation of the points: sum(area_t * mean corner depth).

    ``keep`` maps the triangles' centroids (T, 2) to a bool per triangle (e.g. "inside the outline");
    all triangles are kept when not given. Returns (volume, triangulated area).
    """
    p = np.asarray(xy, dtype=np.float64)
    d = np.asarray(depth, dtype=np.float64)
    if p.shape[0] < 3:
        return 0.0, 0.0
    try:
        tri = Delaunay(p)
    except QhullError:
        return 0.0, 0.0
    s = tri.simplices
    if keep is not None:
        s = s[np.asarray(keep(p[s].mean(axis=1)), dtype=bool)]
    a, b, c = p[s[:, 0]], p[s[:, 1]], p[s[:, 2]]
    area = 0.5 * np.abs((b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0]))
    vol = float((area * d[s].mean(axis=1)).sum())
    return vol, float(area.sum())
