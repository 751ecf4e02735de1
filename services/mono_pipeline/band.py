"""Camera-only candidates: residual parallax below the road plane on the road band, accumulated across frames
on a bird's-eye grid with the known motion, bright thin features (lane paint) masked with the image itself.

Each search: motion depth (services/mono_pipeline/depth_motion.py) over the band's image box at a decimated
scale; the height map's background (block medians, median-smoothed: the road's crown and cross slope, the
body's pitch, roll and heave) removed; every bird's-eye cell (vehicle frame, ``cell_m``) samples the band
through a lookup table computed once per camera config. The grid keeps an inverse-variance weighted mean
depth (weight: the squared parallax of one metre) carried along with the vehicle's motion and decayed, so a
pothole seen by several frames stands out of the noise while one frame's flow error does not; the evidence is
the mean over the larger of its standard error and the spread of the grid row (the flow's real noise at that
distance). Bright parts of the current image (a white top-hat, large connected parts: paint lines and dashes,
whose edges fool the flow along the line) take no weight. Candidates: connected parts deeper than
``min_depth_m`` with enough evidence, at least ``min_size_m`` across both ways and not a thin elongated
stripe, as boxes in the current frame, strongest first.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import cv2
import numpy as np

from services.mono_pipeline.camera_model import CameraModel
from services.mono_pipeline.depth_motion import MotionDepth
from services.mono_pipeline.depth_source import Box, DepthError, FramePair
from services.mono_pipeline.motion import PlanarMotion
from services.mono_pipeline.paint import paint_mask
from services.mono_pipeline.roi import clip_box, road_band

LONG_EDGE_M = 2.0  # a part longer than this (and three times its width) is an edge along the road
BORDER_PX = 24  # band cells this near the border of either frame take no part (warp and flow edge effects)
FLOW_SIGMA_PX = 0.12  # DIS residual noise on asphalt texture, band scale (what the z-score is measured against)


@dataclass(frozen=True)
class BandSettings:
    near_m: float
    far_m: float
    half_width_m: float
    scale: float
    min_depth_m: float
    min_size_m: float
    max_rois: int
    cell_m: float = 0.05
    decay: float = 0.6  # weight kept per search (older evidence fades)
    min_z: float = 3.5  # the accumulated mean depth over its standard error
    paint_dn: float = 40.0  # brighter than the local median by this many grey levels: paint
    max_aspect: float = 3.5  # a part longer than this many times its width ...
    stripe_width_m: float = 0.3  # ... and narrower than this is a stripe, not a pothole


@dataclass
class Candidate:
    box: Box  # frame pixels, padded
    centre_m: tuple[float, float]  # vehicle frame
    depth_m: float
    z: float


def background(h: np.ndarray, valid: np.ndarray, block: tuple[int, int] = (8, 40), window: int = 5) -> np.ndarray:
    """The road's own height under the band: medians of blocks of cells (rows, columns), each replaced by the
    median of the window x window blocks around it (a pothole fills a few blocks at most), interpolated back.
    It follows what a plane cannot: the crown and cross slope of the road, the body's pitch and roll."""
    bh, bw = block
    nr, nc = math.ceil(h.shape[0] / bh), math.ceil(h.shape[1] / bw)
    hv = np.full((nr * bh, nc * bw), np.nan, np.float32)
    hv[: h.shape[0], : h.shape[1]] = np.where(valid, h, np.nan)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # blocks with no valid cell
        blocks = np.nanmedian(hv.reshape(nr, bh, nc, bw).transpose(0, 2, 1, 3).reshape(nr, nc, -1), axis=2)
        r = window // 2
        padded = np.pad(blocks, r, mode="edge")
        win = np.lib.stride_tricks.sliding_window_view(padded, (window, window)).reshape(nr, nc, -1)
        smooth = np.nanmedian(win, axis=2)
    fill = float(np.nanmedian(smooth)) if np.isfinite(smooth).any() else 0.0
    smooth = np.nan_to_num(smooth, nan=fill).astype(np.float32)
    # block centres to cells: resize with half-block alignment (INTER_LINEAR on the block grid)
    full = cv2.resize(smooth, (nc * bw, nr * bh), interpolation=cv2.INTER_LINEAR)
    return np.asarray(full[: h.shape[0], : h.shape[1]], dtype=np.float32)


class BandSearch:
    def __init__(self, cam: CameraModel, s: BandSettings) -> None:
        self.cam = cam
        self.s = s
        self.source = MotionDepth(cam, preset="ultrafast", max_crop_px=4096)
        self.source.flow.setFinestScale(0)  # the presets stop at 1/4 or 1/2: the parallax is sub-pixel
        self.source.flow.setPatchSize(8)
        self.source.flow.setPatchStride(4)
        self.source.flow.setGradientDescentIterations(12)
        self.source.flow.setVariationalRefinementIterations(0)
        band = road_band(cam, s.near_m, s.far_m, s.half_width_m)
        if band is None:
            raise DepthError(f"the road band {s.near_m}-{s.far_m} m is not in the image")
        self.band = (band[0], max(band[1], self.source.top), band[2], band[3])
        # the bird's-eye grid: rows = x (far at row 0), columns = y (left at column 0)
        self.nx = math.ceil((s.far_m - s.near_m) / s.cell_m)
        self.ny = math.ceil(2 * s.half_width_m / s.cell_m)
        xs = s.far_m - (np.arange(self.nx) + 0.5) * s.cell_m
        ys = s.half_width_m - (np.arange(self.ny) + 0.5) * s.cell_m
        self.gx, self.gy = np.meshgrid(xs, ys, indexing="ij")
        uv = cam.project(np.column_stack([self.gx.ravel(), self.gy.ravel(), np.zeros(self.gx.size)]))
        self.grid_uv = uv.reshape(self.nx, self.ny, 2)
        self.sum_wd = np.zeros((self.nx, self.ny), np.float32)
        self.sum_w = np.zeros((self.nx, self.ny), np.float32)

    def _grid_maps(self, px_per_cell: float) -> tuple[np.ndarray, np.ndarray]:
        x0, y0 = self.band[0], self.band[1]
        mx = ((self.grid_uv[:, :, 0] - x0 + 0.5) / px_per_cell - 0.5).astype(np.float32)
        my = ((self.grid_uv[:, :, 1] - y0 + 0.5) / px_per_cell - 0.5).astype(np.float32)
        return np.nan_to_num(mx, nan=-10.0), np.nan_to_num(my, nan=-10.0)

    def carry(self, motion: PlanarMotion) -> None:
        """Move the grid's evidence into the new current vehicle frame (the vehicle moved by ``motion``)."""
        s = self.s
        c, sn = math.cos(motion.dyaw), math.sin(motion.dyaw)
        # current cell (row r, column q) is p = (far - (r + .5) e, hw - (q + .5) e); the same ground point in the
        # earlier frame is p' = Rz p + (dx, dy) (PlanarMotion.to_earlier), its cell row' = (far - x') / e - .5,
        # column' = (hw - y') / e - .5: an affine map of (q, r), as warpAffine's inverse map wants it
        e, far, hw = s.cell_m, s.far_m, s.half_width_m
        m = np.array(
            [
                [c, sn, (hw - (sn * (far - 0.5 * e) + c * (hw - 0.5 * e) + motion.dy)) / e - 0.5],
                [-sn, c, (far - (c * (far - 0.5 * e) - sn * (hw - 0.5 * e) + motion.dx)) / e - 0.5],
            ]
        )
        flags = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
        size = (self.ny, self.nx)
        self.sum_wd = np.asarray(cv2.warpAffine(self.sum_wd, m, size, flags=flags, borderValue=0.0), np.float32)
        self.sum_w = np.asarray(cv2.warpAffine(self.sum_w, m, size, flags=flags, borderValue=0.0), np.float32)

    def paint_mask(self, gray: np.ndarray) -> np.ndarray:
        """Band-scale mask of the paint in the current image."""
        x0, y0, x1, y1 = self.band
        size = (max(8, round((x1 - x0) * self.s.scale)), max(8, round((y1 - y0) * self.s.scale)))
        small = cv2.resize(gray[y0:y1, x0:x1], size, interpolation=cv2.INTER_AREA)
        return paint_mask(small, self.s.paint_dn, self.s.scale)

    def search(self, pair: FramePair) -> list[Candidate]:
        """One search on the current pair (its motion set); the grid must already be carried to this frame."""
        hs, _inner, ppc = self.source.residual_heights(
            pair, self.band, self.s.scale, None, with_sensitivity=True, margin_px=BORDER_PX
        )
        h, valid = hs.height, hs.valid.copy()
        paint = self.paint_mask(pair.current)
        if paint.shape == valid.shape:
            valid &= ~paint
        if np.count_nonzero(valid) < 100:
            return []
        depth = -(h - background(h, valid))
        # depth noise per cell: flow sigma over the parallax of one metre (in cells: sensitivity x scale)
        w = np.where(valid, (hs.sensitivity / ppc) ** 2, 0.0).astype(np.float32)
        depth = np.where(valid, np.clip(depth, -0.2, 0.2), 0.0).astype(np.float32)
        mx, my = self._grid_maps(ppc)
        g_d = cv2.remap(depth * w, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)
        g_w = cv2.remap(w, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)
        self.sum_wd = self.sum_wd * np.float32(self.s.decay) + g_d
        self.sum_w = self.sum_w * np.float32(self.s.decay) + g_w
        return self.candidates()

    def candidates(self) -> list[Candidate]:
        s = self.s
        k = (5, 5)
        sw = cv2.blur(self.sum_w, k)
        mean = cv2.blur(self.sum_wd, k) / np.maximum(sw, 1e-9)
        se = FLOW_SIGMA_PX / np.sqrt(np.maximum(sw * 25.0, 1e-9))  # 25 cells in the blur window
        # what the flow really does at each distance: the spread of the mean depth along each grid row
        seen = sw > 1e-6
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # rows not seen
            mv = np.where(seen, mean, np.nan)
            spread = 1.4826 * np.nanmedian(np.abs(mv - np.nanmedian(mv, axis=1, keepdims=True)), axis=1)
        spread = np.nan_to_num(spread, nan=np.inf).astype(np.float32)[:, None]
        z = np.where(seen, mean / np.maximum(se, spread), 0.0)
        mask = ((mean > s.min_depth_m) & (z > s.min_z)).astype(np.uint8)
        n, labels, st, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
        out: list[Candidate] = []
        for i in range(1, n):
            x, y, ww, hh, area = (int(a) for a in st[i])
            if area < 4:
                continue
            pts = np.column_stack(np.nonzero(labels[y : y + hh, x : x + ww] == i)).astype(np.float32)
            (_, _), (e1, e2), _ = cv2.minAreaRect(pts)
            long_m, short_m = max(e1, e2) * s.cell_m + s.cell_m, min(e1, e2) * s.cell_m + s.cell_m
            if short_m < s.min_size_m:
                continue
            if long_m > s.max_aspect * short_m and short_m < s.stripe_width_m:
                continue  # a stripe: paint the mask missed, a crack, a joint
            if long_m > LONG_EDGE_M and long_m > 3.0 * short_m:
                continue  # a long edge along the road: the shoulder's step, a rut
            part = labels == i
            r_sel, c_sel = np.nonzero(part)
            xs, ys = self.gx[r_sel, c_sel], self.gy[r_sel, c_sel]
            pad = 0.35 * max(long_m, 0.3)
            corners = np.array(
                [[a, b, 0.0] for a in (xs.min() - pad, xs.max() + pad) for b in (ys.min() - pad, ys.max() + pad)]
            )
            uv = self.cam.project(corners)
            if not np.all(np.isfinite(uv)):
                continue
            b = clip_box(
                (uv[:, 0].min(), uv[:, 1].min(), uv[:, 0].max(), uv[:, 1].max()), self.cam.width, self.cam.height
            )
            if b is None:
                continue
            out.append(
                Candidate(b, (float(xs.mean()), float(ys.mean())), float(mean[part].max()), float(z[part].max()))
            )
        out.sort(key=lambda c: -c.z)
        return out[: s.max_rois]
