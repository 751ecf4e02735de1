"""Input checks shared by the geometry functions, so bad input fails early with a clear message."""

from __future__ import annotations

import numpy as np

from edge.geometry.errors import DegenerateCloudError, EmptyCloudError, GeometryError


def as_points(points: object, *, name: str = "points", min_points: int = 1) -> np.ndarray:
    """``points`` as a float64 (N, 3) array with the non-finite rows dropped.

    Raises :class:`GeometryError` when the shape is wrong and :class:`EmptyCloudError` when fewer than
    ``min_points`` finite rows remain.
    """
    arr = np.asarray(points, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise GeometryError(f"{name} must be an (N, 3) array of x, y, z; got shape {arr.shape}")
    finite = np.isfinite(arr[:, 0] + arr[:, 1] + arr[:, 2]) if arr.shape[0] else np.zeros(0, dtype=bool)
    if not finite.all():
        bad = ~finite
        finite[bad] = np.isfinite(arr[bad]).all(axis=1)  # a sum can overflow for finite rows
        arr = arr[finite]
    if arr.shape[0] < min_points:
        raise EmptyCloudError(
            f"{name} has {arr.shape[0]} finite points ({int((~finite).sum())} non-finite dropped); "
            f"at least {min_points} needed"
        )
    return arr


def as_unit_vector(v: object, *, name: str) -> np.ndarray:
    """A finite, non-zero 3-vector, normalised."""
    arr = np.asarray(v, dtype=np.float64).reshape(-1)
    if arr.shape != (3,) or not np.isfinite(arr).all():
        raise GeometryError(f"{name} must be a finite 3-vector; got {v!r}")
    norm = float(np.linalg.norm(arr))
    if norm == 0.0:
        raise GeometryError(f"{name} must not be the zero vector")
    return arr / norm


def covariance_eig(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(centroid, eigenvalues ascending, eigenvectors as columns) of the points' covariance."""
    n = points.shape[0]
    centroid = np.ones(n) @ points / n
    centred = points - centroid
    cov = centred.T @ centred / max(n, 1)
    evals, evecs = np.linalg.eigh(cov)
    return centroid, evals, evecs


def check_spans_plane(
    points: np.ndarray, *, rel_tol: float = 1e-9, evals_ascending: np.ndarray | None = None
) -> np.ndarray:
    """Eigenvalues (descending) of the covariance; raises when the points are collinear or coincident."""
    if evals_ascending is None:
        evals_ascending = covariance_eig(points)[1]
    evals = np.asarray(evals_ascending)[::-1]
    if evals[0] <= 0.0:
        raise DegenerateCloudError(f"all {points.shape[0]} points coincide: a surface needs an extent")
    if evals[1] <= rel_tol * evals[0]:
        raise DegenerateCloudError(
            f"the {points.shape[0]} points are collinear (second principal extent "
            f"{np.sqrt(max(evals[1], 0.0)):.3g} vs first {np.sqrt(evals[0]):.3g}): they span no surface"
        )
    return evals
