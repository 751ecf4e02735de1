"""Closed-form triangulation of heights above the road plane from residual flow, on whole cell grids.

For a current pixel u~ = (u, v, 1) the point on its ray at height h seen from the earlier camera is, in
homogeneous earlier pixels, x(h) = Hm u~ + h N u~ (exactly, not a linearisation), with

    d = R^T K^-1 u~ (the ray, vehicle frame), d_z = w . u~,  C' = K (R (Rm c + tm) + t),
    N = K R Rm R^T K^-1,  Hm = C' w^T - c_z N   (Hm: the road-plane homography, z = 0)

(R, t: vehicle -> optical; c: the camera centre; Rm, tm: the planar motion current -> earlier). Both Hm u~
and N u~ are linear in the pixel, so on a grid of cells they are three affine images each: no per-cell
matrix products, no Python loops. A matched earlier pixel m gives two linear equations in h,
h (b_i - m_i b_z) = m_i a_z - a_i (i = x, y; a = Hm u~, b = N u~), solved in least squares per cell.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from services.mono_pipeline.camera_model import CameraModel
from services.mono_pipeline.motion import PlanarMotion


@dataclass(frozen=True)
class PlaneParallax:
    """The two 3x3 maps of one camera and motion: road homography ``hm`` and parallax direction ``n``."""

    hm: np.ndarray
    n: np.ndarray

    def on_cells(self, cell_to_frame: np.ndarray) -> PlaneParallax:
        """The same maps taking crop cells (j, i, 1) instead of frame pixels."""
        return PlaneParallax(self.hm @ cell_to_frame, self.n @ cell_to_frame)


def plane_parallax(cam: CameraModel, motion: PlanarMotion) -> PlaneParallax:
    k, rot, trans = cam.k, cam.rot, cam.trans
    kinv = np.linalg.inv(k)
    c = cam.centre_v
    cy, sy = math.cos(motion.dyaw), math.sin(motion.dyaw)
    rm = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    tm = np.array([motion.dx, motion.dy, 0.0])
    w = (rot.T @ kinv)[2]
    cp = k @ (rot @ (rm @ c + tm) + trans)
    n = k @ rot @ rm @ rot.T @ kinv
    hm = np.outer(cp, w) - c[2] * n
    return PlaneParallax(hm, n)


def _affine(m: np.ndarray, row: int, jj: np.ndarray, ii: np.ndarray) -> np.ndarray:
    return np.asarray(m[row, 0] * jj + m[row, 1] * ii + m[row, 2], dtype=np.float32)


@dataclass
class Heights:
    height: np.ndarray  # (h, w) float32 metres above the road plane (0 where not valid)
    valid: np.ndarray  # (h, w) bool: the earlier pixel lies in the earlier frame and the ray meets the road
    sensitivity: np.ndarray  # (h, w) float32 |d(earlier pixel)/dh| in px per metre (the parallax of 1 m)


def heights(
    pp: PlaneParallax,
    flow: np.ndarray,
    earlier_shape: tuple[int, int],
    *,
    with_sensitivity: bool = False,
    margin_px: float = 0.0,
) -> Heights:
    """Heights of every crop cell from the residual flow (h, w, 2) measured against the earlier frame warped
    onto the crop by ``pp.hm`` (``pp`` on cells: PlaneParallax.on_cells). Cells whose earlier pixel lies
    within ``margin_px`` of the earlier frame's border are not valid (the warp replicates the border there)."""
    hh, ww = flow.shape[:2]
    ii, jj = np.mgrid[0:hh, 0:ww].astype(np.float32)
    hm, n = pp.hm, pp.n
    ax, ay, az = (_affine(hm, r, jj, ii) for r in range(3))
    bx, by, bz = (_affine(n, r, jj, ii) for r in range(3))
    fj, fi = jj + flow[:, :, 0], ii + flow[:, :, 1]
    mz = _affine(hm, 2, fj, fi)
    with np.errstate(divide="ignore", invalid="ignore"):
        mx = _affine(hm, 0, fj, fi) / mz
        my = _affine(hm, 1, fj, fi) / mz
        p, q = bx - mx * bz, mx * az - ax
        r, s = by - my * bz, my * az - ay
        den = p * p + r * r
        h = (p * q + r * s) / den
        ex, ey = ax / az, ay / az
    eh, ew = earlier_shape
    mg = margin_px
    valid = (ex >= mg) & (ex < ew - 1 - mg) & (ey >= mg) & (ey < eh - 1 - mg) & np.isfinite(h) & (den > 1e-12)
    if with_sensitivity:
        with np.errstate(divide="ignore", invalid="ignore"):
            sx, sy_ = (bx * az - ax * bz) / (az * az), (by * az - ay * bz) / (az * az)
            sens = np.sqrt(sx * sx + sy_ * sy_).astype(np.float32)
        sens = np.where(valid, sens, 0.0).astype(np.float32)
    else:
        sens = np.zeros((0, 0), np.float32)
    return Heights(np.where(valid, h, 0.0).astype(np.float32), valid, sens)
