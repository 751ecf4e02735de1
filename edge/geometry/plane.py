"""Road plane: RANSAC with a refit on its inliers, and the signed distance to it.

A plane is ``normal . p + offset = 0`` with a unit ``normal`` pointing up (positive z in the frame it
was fitted in); the signed distance is positive above the plane, so a pothole's depth is ``-distance``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from edge.geometry.errors import DegenerateCloudError, EmptyCloudError, GeometryError

_SCORE_BLOCK = 64  # score points per block of the RANSAC scoring (64 x 200 hypotheses: 100 kB)


@dataclass(frozen=True)
class Plane:
    normal: np.ndarray  # (3,) unit, normal[2] >= 0
    offset: float

    def signed_distance(self, points: np.ndarray) -> np.ndarray:
        return np.asarray(points, dtype=np.float64) @ self.normal + self.offset

    def height_at(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """z of the plane at (x, y) (needs a non-vertical plane)."""
        nx, ny, nz = self.normal
        return -(nx * np.asarray(x) + ny * np.asarray(y) + self.offset) / nz

    def tilt_deg(self) -> float:
        return float(np.degrees(np.arccos(np.clip(abs(self.normal[2]), 0.0, 1.0))))


@dataclass(frozen=True)
class PlaneFit:
    plane: Plane
    inliers: np.ndarray  # bool per input point
    sigma: float  # robust (MAD) sigma of the inlier residuals
    threshold: float  # final inlier threshold


def _oriented(normal: np.ndarray, offset: float) -> Plane:
    if normal[2] < 0:
        normal, offset = -normal, -offset
    return Plane(normal=normal, offset=float(offset))


def fit_plane_lstsq(points: np.ndarray, weights: np.ndarray | None = None) -> Plane:
    """Total-least-squares plane through (weighted) points (smallest singular vector)."""
    p = np.asarray(points, dtype=np.float64)
    if p.shape[0] < 3:
        raise EmptyCloudError(f"a plane needs at least 3 points; got {p.shape[0]}")
    w = np.ones(p.shape[0]) if weights is None else np.asarray(weights, dtype=np.float64)
    wsum = float(w.sum())
    if wsum <= 0:
        raise GeometryError("plane fit weights sum to zero")
    c = (w @ p) / wsum
    q = p - c
    cov = (q.T * w) @ q
    evals, evecs = np.linalg.eigh(cov)
    if evals[1] <= 1e-12 * max(evals[2], 1e-300):
        raise DegenerateCloudError("the plane-fit points are collinear: no unique plane")
    n = evecs[:, 0]
    return _oriented(n, -float(n @ c))


def ransac_plane(
    points: np.ndarray,
    *,
    threshold: float,
    rng: np.random.Generator | int | None = 0,
    iterations: int = 100,
    weights: np.ndarray | None = None,
    max_score_points: int = 1500,
    max_refit_points: int = 20000,
    refits: int = 2,
    sigma_k: float = 3.0,
    min_threshold: float = 0.0,
) -> PlaneFit:
    """RANSAC plane with ``threshold`` (same units as the points), then refits on the inliers.

    Each refit is a weighted least-squares fit on the current inliers, after which the threshold
    becomes ``max(sigma_k * MAD sigma, min_threshold)``, capped by ``threshold``; so a well-behaved
    road ends with a tight inlier band that excludes the shallow rim of a pothole. Deterministic for
    a given ``rng`` (a seed or a Generator). Scores hypotheses on at most ``max_score_points`` points.
    """
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise GeometryError(f"ransac_plane needs (N, 3) points; got shape {p.shape}")
    npts = p.shape[0]
    if npts and not (np.isfinite(p.min()) and np.isfinite(p.max())):  # min/max propagate NaN
        raise GeometryError("ransac_plane got non-finite points")
    w = np.ones(npts) if weights is None else np.asarray(weights, dtype=np.float64)

    def take(idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return p[idx], w[idx]

    plane, sigma, thr = ransac_core(
        take,
        npts,
        threshold=threshold,
        rng=rng,
        iterations=iterations,
        max_score_points=max_score_points,
        max_refit_points=max_refit_points,
        refits=refits,
        sigma_k=sigma_k,
        min_threshold=min_threshold,
    )
    sd = p @ plane.normal
    sd += plane.offset
    inl_all = np.abs(sd, out=sd) <= thr
    return PlaneFit(plane=plane, inliers=inl_all, sigma=sigma, threshold=thr)


def ransac_core(
    take: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]],
    npts: int,
    *,
    threshold: float,
    rng: np.random.Generator | int | None = 0,
    iterations: int = 100,
    max_score_points: int = 1500,
    max_refit_points: int = 20000,
    refits: int = 2,
    sigma_k: float = 3.0,
    min_threshold: float = 0.0,
) -> tuple[Plane, float, float]:
    """:func:`ransac_plane` on ``npts`` (finite) points given by ``take(indices) -> (points, weights)``,
    so a caller need not build them all (a height grid's cells); returns (plane, sigma, threshold)."""
    if npts < 3:
        raise EmptyCloudError(f"a plane needs at least 3 points; got {npts}")
    if threshold <= 0:
        raise GeometryError(f"RANSAC threshold must be > 0; got {threshold}")
    gen = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    score_idx = gen.choice(npts, size=max_score_points, replace=False) if npts > max_score_points else None
    ps, ws = take(np.arange(npts) if score_idx is None else score_idx)
    samples = (
        np.stack([gen.choice(npts, size=3, replace=False) for _ in range(iterations)])
        if npts < 64
        else (gen.integers(0, npts, size=(iterations, 3)))
    )
    a, b, c = (take(samples[:, k])[0] for k in range(3))
    normals = np.cross(b - a, c - a)
    norms = np.linalg.norm(normals, axis=1)
    span = float(np.max(np.linalg.norm(b - a, axis=1)))
    good = norms > 1e-12 * max(span * span, 1e-300)
    if not good.any():
        raise DegenerateCloudError("every RANSAC sample was collinear: the points span no plane")
    normals = normals[good] / norms[good, None]
    offsets = -np.einsum("ij,ij->i", normals, a[good])
    # weighted inlier count of each hypothesis, over blocks of score points (small reused buffers)
    scores = np.zeros(normals.shape[0])
    normals_t = normals.T
    for k in range(0, ps.shape[0], _SCORE_BLOCK):
        dist = ps[k : k + _SCORE_BLOCK] @ normals_t  # (block, n_hyp)
        dist += offsets
        np.abs(dist, out=dist)
        scores += ws[k : k + _SCORE_BLOCK] @ np.less_equal(dist, threshold, out=dist)  # 1.0 / 0.0 each
    best = int(np.argmax(scores))
    plane = _oriented(normals[best], float(offsets[best]))
    # refits use at most ~max_refit_points points (a regular stride: deterministic, spatially even)
    stride = max(1, npts // max_refit_points)
    ps_r, w_r = take(np.arange(0, npts, stride))
    inl = np.abs(plane.signed_distance(ps_r)) <= threshold
    thr = threshold
    for _ in range(max(refits, 1)):
        if inl.sum() < 3:
            break
        try:
            plane = fit_plane_lstsq(ps_r[inl], w_r[inl])
        except DegenerateCloudError:
            break
        res = np.abs(plane.signed_distance(ps_r))
        sigma = 1.4826 * float(np.median(res[inl]))
        thr = min(threshold, max(sigma_k * sigma, min_threshold))
        new = res <= thr
        if new.sum() < 3:
            break
        inl = new
    res_r = np.abs(plane.signed_distance(ps_r))
    sigma = 1.4826 * float(np.median(res_r[inl])) if inl.any() else float("nan")
    return plane, sigma, thr
