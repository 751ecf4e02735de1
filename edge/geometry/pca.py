"""PCA alignment of a cloud to the X-Y plane (Pan et al., first step of the 3D-profile method).

The aligned frame has its origin at the cloud's centroid, z along the surface normal (the smallest
principal axis) pointing "up", x along the largest principal axis and y = z x x (right-handed).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from edge.geometry.validate import as_points, as_unit_vector, check_spans_plane, covariance_eig


@dataclass(frozen=True)
class Alignment:
    """A rigid transform: ``aligned = (p - origin) @ rotation.T``; rotation rows are the new axes."""

    origin: np.ndarray  # (3,) in the input frame
    rotation: np.ndarray  # (3, 3), rows = aligned x, y, z axes expressed in the input frame

    def to_aligned(self, points: np.ndarray) -> np.ndarray:
        return (np.asarray(points, dtype=np.float64) - self.origin) @ self.rotation.T

    def to_input(self, points: np.ndarray) -> np.ndarray:
        return np.asarray(points, dtype=np.float64) @ self.rotation + self.origin

    @property
    def up(self) -> np.ndarray:
        """The aligned z axis (surface normal, up) in the input frame."""
        return self.rotation[2].copy()


def _frame_from_normal(normal: np.ndarray, x_hint: np.ndarray) -> np.ndarray:
    z = normal / np.linalg.norm(normal)
    x = x_hint - np.dot(x_hint, z) * z
    if np.linalg.norm(x) < 1e-9:  # hint parallel to the normal: any perpendicular axis
        trial = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        x = trial - np.dot(trial, z) * z
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return np.vstack([x, y, z])


def pca_align(points: np.ndarray, *, up: np.ndarray | None = None) -> Alignment:
    """Align ``points`` (N, 3) so the best-fit plane is the X-Y plane.

    ``up``: the direction (input frame) that counts as up; the normal is flipped to agree with it.
    When not given, up is the side of the surface the sensor is on, the sensor being the input frame's
    origin (a sensor looks at the road from above); when the origin lies on the surface, +z of the input.
    Raises :class:`~edge.geometry.errors.GeometryError` for empty, non-finite-only or collinear clouds.
    """
    return pca_align_checked(as_points(points, min_points=3), up=up)


def pca_align_checked(pts: np.ndarray, *, up: np.ndarray | None = None) -> Alignment:
    """:func:`pca_align` for finite (N, 3) points; raises for coincident or collinear ones."""
    centroid, evals, evecs = covariance_eig(pts)  # ascending
    check_spans_plane(pts, evals_ascending=evals)
    normal = evecs[:, 0]
    major = evecs[:, 2]
    if up is not None:
        ref = as_unit_vector(up, name="up")
    else:
        to_sensor = -centroid
        scale = float(np.sqrt(evals[2]))
        if abs(float(np.dot(to_sensor, normal))) > 1e-6 * max(scale, 1e-12):
            ref = to_sensor
        else:
            ref = np.array([0.0, 0.0, 1.0])
    if np.dot(normal, ref) < 0:
        normal = -normal
    return Alignment(origin=centroid, rotation=_frame_from_normal(normal, major))


def plane_align(points: np.ndarray, normal: np.ndarray, offset: float) -> Alignment:
    """Alignment to a known plane ``normal . p + offset = 0`` (normal = up), x along the major axis.

    The origin is the centroid projected onto the plane, so aligned z is the signed height above it.
    """
    pts = as_points(points, min_points=1)
    n_raw = np.asarray(normal, dtype=np.float64)
    norm = float(np.linalg.norm(n_raw))
    n = as_unit_vector(n_raw, name="plane normal")
    off = float(offset) / norm
    centroid = pts.mean(axis=0)
    origin = centroid - (np.dot(n, centroid) + off) * n
    centred = pts - centroid
    flat = centred - np.outer(centred @ n, n)
    if pts.shape[0] >= 2 and np.abs(flat).max() > 0:
        _, _, vt = np.linalg.svd(flat[:: max(1, pts.shape[0] // 20000)], full_matrices=False)
        major = vt[0]
    else:
        major = np.array([1.0, 0.0, 0.0])
    return Alignment(origin=origin, rotation=_frame_from_normal(n, major))
