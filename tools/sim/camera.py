"""The simulated forward camera: 1280x720 frames of the road, a video OpenCV reads, and its stamp sidecar.

Per pixel (float32, whole image at once): a pinhole ray's world direction is linear in the pixel's (u, v), so
each component is an outer sum of a row and a column; the ray meets the intact road (grade and crown, in the
route frame linearised at the vehicle: the lower of two planes) analytically. Pixels whose ray can meet a
feature (the projection of the feature's bounding box: its footprint and height range) are ray-cast like the
LiDAR's (tools/sim/raycast.py: occlusion, steep walls), only those. The asphalt texture is a precomputed
tileable image fixed in world coordinates (5 mm texels), sampled with cv2.remap on float32 maps relative to a
tile corner near the vehicle, so optical flow between frames is real. Potholes are darker and shaded by their
surface normal; water is a dark mirror of the sky; lane paint is bright; shadows darken. Gaussian sensor noise
(sigma 2 DN, four precomputed frames). Beyond MAX_RANGE_M the sky. Written as MJPG in an AVI with
``camera.stamps.csv`` (relative device stamps, drivers/camera_stamps.py).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from drivers.camera_stamps import SidecarWriter, sidecar_path
from edge.config.schema import CameraConfig
from tools.sim.distractors import ALBEDO, Distractor
from tools.sim.potholes import Pothole
from tools.sim.raycast import cast_rays, max_slope
from tools.sim.road import PAINT_WIDTH_M
from tools.sim.surface import OFF_ROAD_ALBEDO, PAINT_ALBEDO, Groups, Surface
from tools.sim.vehicle import Trajectory, rpy_matrix

TEXEL_M = 0.005
TILE = 512
MAX_RANGE_M = 80.0
SUN = np.array([0.3, -0.4, 0.87]) / np.linalg.norm([0.3, -0.4, 0.87])
NOISE_DN = 2.0
SKY_BGR = np.array([235.0, 205.0, 175.0])
WATER_TINT_BGR = (12.0, 6.0, 0.0)  # a bluish reflection of the sky
BOX_MARGIN_M = 0.05  # around a feature's box when finding the pixels that can see it
MARCH_STEP_M = 0.03  # coarser than the LiDAR's: a pixel's footprint on the road is centimetres long
MARCH_MAX = 40
FIXED_POINT_STEPS = 3  # on smooth features: a third of the error or less remains after each
CHUNK = 16384
COARSE = 4  # pixel spacing of the ray-cast grid on smooth features
COARSE_SPREAD_M = 0.05  # a cell whose corners' ranges change by more is ray-cast at full resolution


def asphalt_texture(seed: int) -> np.ndarray:
    """A tileable float32 texture around 1.0 (aggregate grains on several scales)."""
    rng = np.random.default_rng([seed, 0xA5F])
    tex = np.zeros((TILE, TILE))
    f = np.fft.fftfreq(TILE)
    f2 = f[:, None] ** 2 + f[None, :] ** 2
    for sigma, amp in ((0.7, 0.18), (2.0, 0.12), (6.0, 0.06)):
        n = np.fft.ifft2(np.fft.fft2(rng.normal(0, 1, (TILE, TILE))) * np.exp(-2 * (np.pi * sigma) ** 2 * f2)).real
        tex += amp * n / max(float(n.std()), 1e-6)  # a periodic blur: the tile wraps seamlessly
    return (1.0 + tex).astype(np.float32)


@dataclass
class _View:
    """The geometry of one frame."""

    o: np.ndarray  # camera centre (world)
    m: np.ndarray  # world-from-camera rotation (camera frame: x forward, y left, z up)
    surf: Surface  # the features within range
    s0: float  # the route frame linearised at the vehicle: origin (cx, cy) at s0, heading (c, sn)
    cx: float
    cy: float
    c: float
    sn: float
    top: int  # rows above it are all sky
    lam: np.ndarray  # (H, W) float32 ray parameter of the hit along [1, -xo, -yo] (0 for the sky)
    road: np.ndarray  # (H, W) bool: a surface hit within MAX_RANGE_M
    feat: np.ndarray = field(default_factory=lambda: np.zeros(0, np.intp))  # pixels that can see a pothole
    groups: Groups = field(default_factory=list)  # the potholes' candidates, as indices into feat
    factor: np.ndarray | None = None  # (H * W,) float32 albedo factor: shading by normals, distractors' albedo


def _footprint(f: Pothole | Distractor) -> tuple[float, float] | None:
    """Half extents (along, across its yaw) of a rectangle around a distractor's mask; None: a pothole's circle."""
    if isinstance(f, Pothole):
        return None
    return f.spec.length_m / 2 * 1.08 + 0.05, f.spec.width_m / 2 * 1.08 + 0.05


_EDGES = [(i, i ^ bit) for i in range(8) for bit in (1, 2, 4) if i < i ^ bit]


class CameraSim:
    def __init__(self, surface: Surface, traj: Trajectory, cfg: CameraConfig, seed: int) -> None:
        self.surface = surface
        self.traj = traj
        self.cfg = cfg
        self.seed = seed
        k = cfg.intrinsics
        self.xo = (np.arange(cfg.width, dtype=np.float64) - k.cx) / k.fx
        self.yo = (np.arange(cfg.height, dtype=np.float64) - k.cy) / k.fy
        self.norm = np.sqrt(1.0 + self.xo[None, :] ** 2 + self.yo[:, None] ** 2)
        self.lam_max = (MAX_RANGE_M / self.norm).astype(np.float32)  # ray parameter at the range limit
        ex = cfg.extrinsic
        self.r_ext = rpy_matrix(*(math.radians(a) for a in ex.rpy_deg))
        self.t_ext = np.asarray(ex.xyz_m, dtype=np.float64)
        self.tex = asphalt_texture(seed)
        rng = np.random.default_rng([seed, 0xCA3])
        self.noise = [rng.normal(0, NOISE_DN, (cfg.height, cfg.width)).astype(np.float32) for _ in range(4)]
        self.sky = [[np.clip(sky + n, 0, 255).astype(np.uint8) for sky in SKY_BGR] for n in self.noise]

    def frame_time(self, k: int) -> float:
        return k / self.cfg.fps

    def n_frames(self) -> int:
        return int(self.traj.duration_s * self.cfg.fps)

    def _component(
        self, m: np.ndarray, w: np.ndarray, rows: slice = slice(None), cols: slice = slice(None)
    ) -> np.ndarray:
        """float32 w . (m @ [1, -xo, -yo]) for a block of pixels (an outer sum of a column and a row)."""
        q = m.T @ w
        col = (q[0] - q[2] * self.yo[rows]).astype(np.float32)
        row = (-q[1] * self.xo[cols]).astype(np.float32)
        return np.add.outer(col, row)

    def _rays(self, pix: np.ndarray, m: np.ndarray) -> np.ndarray:
        """(N, 3) unit world directions of flat pixel indices."""
        w = self.cfg.width
        d = np.stack([np.ones(pix.size), -self.xo[pix % w], -self.yo[pix // w]], axis=1)
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        return d @ m.T

    def _plane(
        self,
        m: np.ndarray,
        o: np.ndarray,
        s0: float,
        oa: float,
        ob: float,
        tan: np.ndarray,
        nrm: np.ndarray,
        rows: slice,
        cols: slice,
    ) -> np.ndarray:
        """float32 ray parameter of the intact road's hit for a block (huge where the ray misses)."""
        spec = self.surface.road.spec
        g, cs = spec.grade, spec.cross_slope
        big = self._component(m, np.array([0.0, 0.0, 1.0]) - g * tan, rows, cols)
        across = self._component(m, cs * nrm, rows, cols)
        lam = None
        for sign in (1.0, -1.0):  # the crown: the ray is below the road once below both planes
            num = np.float32(g * s0 + g * oa - sign * cs * ob - o[2])
            den = np.add(big, across) if sign > 0 else np.subtract(big, across)
            np.minimum(den, np.float32(-1e-9), out=den)
            np.divide(num, den, out=den)
            lam = den if lam is None else np.maximum(lam, den, out=lam)
        assert lam is not None
        return lam

    def _view(self, k: int) -> _View:
        cfg = self.cfg
        h = cfg.height
        pose = self.traj.pose(self.frame_time(k))
        rb = pose.rotation()[0]
        o = np.array([pose.x[0], pose.y[0], pose.z[0]]) + rb @ self.t_ext
        m = rb @ self.r_ext
        surf = self.surface.around(float(o[0]), float(o[1]), MAX_RANGE_M)
        road = surf.road
        s0 = float(pose.s[0])
        psi = float(road.heading(s0))
        rcx, rcy = (float(v) for v in road.point(s0, 0.0))
        c, sn = math.cos(psi), math.sin(psi)
        tan, nrm = np.array([c, sn, 0.0]), np.array([-sn, c, 0.0])
        rel = o - np.array([rcx, rcy, 0.0])
        oa, ob = float(rel @ tan), float(rel @ nrm)
        # the first row that sees the road, from every 16th column (and the last), two rows of margin
        cols = np.r_[0 : cfg.width : 16, cfg.width - 1]
        sub = self._plane_cols(m, o, s0, oa, ob, tan, nrm, cols)
        hit_rows = np.flatnonzero((sub < self.lam_max[:, cols]).any(axis=1))
        top = max(int(hit_rows[0]) - 2, 0) if hit_rows.size else h
        lam = np.zeros((h, cfg.width), np.float32)
        road_px = np.zeros((h, cfg.width), bool)
        if top < h:
            blk = self._plane(m, o, s0, oa, ob, tan, nrm, slice(top, h), slice(None))
            ok = np.less(blk, self.lam_max[top:], out=road_px[top:])
            np.multiply(blk, ok, out=lam[top:])
        view = _View(o, m, surf, s0, rcx, rcy, c, sn, top, lam, road_px)
        self._features(view)
        return view

    def _plane_cols(
        self,
        m: np.ndarray,
        o: np.ndarray,
        s0: float,
        oa: float,
        ob: float,
        tan: np.ndarray,
        nrm: np.ndarray,
        cols: np.ndarray,
    ) -> np.ndarray:
        xo = self.xo
        try:
            self.xo = xo[cols]
            return self._plane(m, o, s0, oa, ob, tan, nrm, slice(None), slice(None))
        finally:
            self.xo = xo

    def _block_xy(
        self, v: _View, rect: tuple[int, int, int, int], x0: float, y0: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """float32 world (x - x0, y - y0) of the hits in a pixel block."""
        u0, u1, r0, r1 = rect
        rows, cols = slice(r0, r1), slice(u0, u1)
        lam = v.lam[rows, cols]
        x = np.float32(v.o[0] - x0) + lam * self._component(v.m, np.array([1.0, 0.0, 0.0]), rows, cols)
        y = np.float32(v.o[1] - y0) + lam * self._component(v.m, np.array([0.0, 1.0, 0.0]), rows, cols)
        return x, y

    def _candidates(self, v: _View, f: Pothole | Distractor, rect: tuple[int, int, int, int]) -> np.ndarray:
        """Flat indices of the road pixels of rect whose hit lies on (or, raised, in front of) f's footprint."""
        u0, u1, r0, r1 = rect
        x, y = self._block_xy(v, rect, f.cx, f.cy)
        pad = np.float32(0.02)
        if isinstance(f, Distractor) and f.spec.height_m > 0:
            # the ray meets it up to its height before the road: pad by the ray's run per rise
            rows, cols = slice(r0, r1), slice(u0, u1)
            run = np.hypot(
                self._component(v.m, np.array([1.0, 0.0, 0.0]), rows, cols),
                self._component(v.m, np.array([0.0, 1.0, 0.0]), rows, cols),
            )
            rise = np.maximum(-self._component(v.m, np.array([0.0, 0.0, 1.0]), rows, cols), np.float32(1e-4))
            pad = pad + np.float32(1.25 * (f.spec.height_m + 0.01)) * run / rise
        fp = _footprint(f)
        if fp is None:
            inside = x * x + y * y < (np.float32(f.bound_m) + pad) ** 2
        else:
            c, s = np.float32(math.cos(f.yaw)), np.float32(math.sin(f.yaw))
            inside = (np.abs(x * c + y * s) < fp[0] + pad) & (np.abs(y * c - x * s) < fp[1] + pad)
        blk = np.flatnonzero(inside & v.road[r0:r1, u0:u1])
        return (blk // (u1 - u0) + r0) * self.cfg.width + blk % (u1 - u0) + u0

    def _features(self, v: _View) -> None:
        """Ray-cast the pixels that can see a feature (smooth ones on a coarse grid, interpolated), shade them by
        the feature's normal, darken distractors' footprints; keep the potholes' pixels for their appearance."""
        cfg = self.cfg
        surf = v.surf
        feats: list[Pothole | Distractor] = [*surf.potholes, *surf.distractors]
        rects = [self._rect(v, f) for f in feats]
        cands = [
            self._candidates(v, f, r) if r is not None else np.zeros(0, np.intp)
            for f, r in zip(feats, rects, strict=True)
        ]
        if not any(c.size for c in cands):
            return
        heights = [i for i, f in enumerate(feats) if isinstance(f, Pothole) or f.spec.height_m != 0.0]
        smooth = [i for i in heights if math.isfinite(max_slope(feats[i]))]
        n = cfg.height * cfg.width
        flags = np.zeros(n, bool)
        for i in heights:
            if i not in smooth:
                flags[cands[i]] = True
        full = np.flatnonzero(flags)
        flags[:] = False
        for i in smooth:
            flags[cands[i]] = True
        flags[full] = False
        coarse = np.flatnonzero(flags)
        hf = [feats[i] for i in heights]
        factor = np.ones(n, np.float32)
        touched = False
        shade_pix = np.zeros(0, np.intp)
        if full.size:
            shade_pix = self._cast_pixels(v, full, hf, factor)
            touched = touched or shade_pix.size > 0
        if coarse.size:
            rough = self._cast_coarse(v, coarse, hf, factor)
            touched = True
            if rough.size:  # cells across a wall or an occlusion edge: at full resolution
                self._cast_pixels(v, rough, hf, factor)
        for i, f in enumerate(feats):  # a marched ray may end in a neighbouring pothole
            r = rects[i]
            if r is not None and isinstance(f, Pothole) and shade_pix.size:
                u0, u1, r0, r1 = r
                col, row = shade_pix % cfg.width, shade_pix // cfg.width
                cands[i] = np.union1d(cands[i], shade_pix[(col >= u0) & (col < u1) & (row >= r0) & (row < r1)])
        for f, c in zip(feats, cands, strict=True):  # distractors' albedo at their final hits
            if isinstance(f, Distractor) and c.size and ALBEDO[f.spec.kind] != 1.0:
                x, y = self._xy(v, c)
                m = f.mask(x, y)
                if m.any():
                    factor[c[m]] *= np.float32(ALBEDO[f.spec.kind])
                    touched = True
        pots = [(f, c) for f, c in zip(feats, cands, strict=True) if isinstance(f, Pothole) and c.size]
        if pots:
            flags[:] = False
            for _, c in pots:
                flags[c] = True
            v.feat = np.flatnonzero(flags)
            v.groups = [(f, np.searchsorted(v.feat, c)) for f, c in pots]
        v.factor = factor if touched else None

    def _cast_pixels(self, v: _View, pix: np.ndarray, hf: list, factor: np.ndarray) -> np.ndarray:
        """Ray-cast pixels at full resolution (in chunks) into v.lam; shading into factor; the marched pixels."""
        lam = v.lam.reshape(-1)
        out = []
        for i in range(0, pix.size, CHUNK):  # chunks: temporaries that stay in the cache
            px = pix[i : i + CHUNK]
            d = self._rays(px, v.m)
            res = cast_rays(
                v.surf,
                np.broadcast_to(v.o, (px.size, 3)).copy(),
                d,
                hf,
                roughness=False,
                max_range=MAX_RANGE_M,
                march_step_m=MARCH_STEP_M,
                march_max=MARCH_MAX,
                fixed_point_steps=FIXED_POINT_STEPS,
            )
            hit = np.isfinite(res.r)
            lam[px[hit]] = (res.r[hit] / self.norm.reshape(-1)[px[hit]]).astype(np.float32)
            sel = np.flatnonzero(res.marched & hit)
            if sel.size:  # shading by the feature's normal (central differences)
                p = v.o + res.r[sel, None] * d[sel]
                factor[px[sel]] = self._shade(v.surf, p[:, 0], p[:, 1])
                out.append(px[sel])
        return np.concatenate(out) if out else np.zeros(0, np.intp)

    def _cast_coarse(self, v: _View, pix: np.ndarray, hf: list, factor: np.ndarray) -> np.ndarray:
        """Pixels that see only smooth features (a speed hump, a rut): ray-cast every COARSE-th pixel of their
        bounding rectangle, the change of the hit and the shading interpolated bilinearly in between. Returns
        the pixels of cells whose corners disagree (on and off the feature, or ranges COARSE_SPREAD_M apart)."""
        cfg = self.cfg
        k = cfg.intrinsics
        col, row = pix % cfg.width, pix // cfg.width
        u0, v0 = int(col.min()), int(row.min())
        nu = (int(col.max()) - u0) // COARSE + 2
        nv = (int(row.max()) - v0) // COARSE + 2
        uu = (u0 + COARSE * np.arange(nu, dtype=np.float64))[None, :].repeat(nv, 0).ravel()
        vv = (v0 + COARSE * np.arange(nv, dtype=np.float64))[:, None].repeat(nu, 1).ravel()
        d = np.stack([np.ones(uu.size), -(uu - k.cx) / k.fx, -(vv - k.cy) / k.fy], axis=1)
        norm = np.linalg.norm(d, axis=1)
        d = (d / norm[:, None]) @ v.m.T
        o = np.broadcast_to(v.o, d.shape).copy()
        plane = cast_rays(v.surf, o, d, [], roughness=False).r
        res = cast_rays(
            v.surf,
            o,
            d,
            hf,
            roughness=False,
            march_step_m=MARCH_STEP_M,
            march_max=MARCH_MAX,
            fixed_point_steps=FIXED_POINT_STEPS,
        )
        dlam = np.where(np.isfinite(res.r) & np.isfinite(plane), (res.r - plane) / norm, 0.0)
        shade = np.ones(uu.size)
        sel = np.flatnonzero(res.marched & np.isfinite(res.r))
        if sel.size:
            p = v.o + res.r[sel, None] * d[sel]
            shade[sel] = self._shade(v.surf, p[:, 0], p[:, 1])
        width = 4096  # remap's maps are images (under 32767 wide)
        pad = -pix.size % width
        mx = np.pad((col - u0) / COARSE, (0, pad)).astype(np.float32).reshape(-1, width)
        my = np.pad((row - v0) / COARSE, (0, pad)).astype(np.float32).reshape(-1, width)
        grid = np.stack([dlam, shade], axis=1).astype(np.float32).reshape(nv, nu, 2)
        val = cv2.remap(grid, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE).reshape(-1, 2)[: pix.size]
        lam = v.lam.reshape(-1)
        lam[pix] += val[:, 0]
        factor[pix] = val[:, 1]
        moved = (dlam != 0).reshape(nv, nu)
        rng = (dlam * norm).reshape(nv, nu)
        corners = [
            (slice(0, -1), slice(0, -1)),
            (slice(0, -1), slice(1, None)),
            (slice(1, None), slice(0, -1)),
            (slice(1, None), slice(1, None)),
        ]
        m = [moved[c] for c in corners]
        r = [rng[c] for c in corners]
        spread = np.maximum.reduce(r) - np.minimum.reduce(r)
        bad = ~((m[0] == m[1]) & (m[0] == m[2]) & (m[0] == m[3])) | (spread > COARSE_SPREAD_M)
        cell = bad[(row - v0) // COARSE, (col - u0) // COARSE]
        return pix[cell]

    def _xy(self, v: _View, pix: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World (x, y) of the hits of flat pixel indices."""
        w = self.cfg.width
        lam = v.lam.reshape(-1)[pix].astype(np.float64)
        xo, yo = self.xo[pix % w], self.yo[pix // w]
        out = []
        for axis in (0, 1):
            q = v.m[axis]
            out.append(v.o[axis] + lam * (q[0] - q[1] * xo - q[2] * yo))
        return out[0], out[1]

    @staticmethod
    def _shade(surf: Surface, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        e = 0.01
        xx = np.concatenate([x + e, x - e, x, x])
        yy = np.concatenate([y, y, y + e, y - e])
        h = surf.feature_height(xx, yy).reshape(4, -1)
        fx = (h[0] - h[1]) / (2 * e)
        fy = (h[2] - h[3]) / (2 * e)
        n = np.stack([-fx, -fy, np.ones_like(fx)], axis=1)
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        return np.clip(n @ SUN, 0.15, 1.0) / SUN[2]

    def _rect(self, v: _View, f: Pothole | Distractor) -> tuple[int, int, int, int] | None:
        """The pixel rectangle (u0, u1, v0, v1) that the feature's box (footprint, height range) projects
        into, the box clipped to the space in front of the camera; None if it is outside the image."""
        cfg = self.cfg
        k = cfg.intrinsics
        b = f.bound_m + BOX_MARGIN_M
        if isinstance(f, Pothole):
            lo, hi = -f.spec.depth_m, 0.0
        else:
            lo, hi = min(f.spec.height_m, 0.0), max(f.spec.height_m, 0.0)
        a = (f.cx - v.cx) * v.c + (f.cy - v.cy) * v.sn
        t = -(f.cx - v.cx) * v.sn + (f.cy - v.cy) * v.c
        zb = float(v.surf.road.base_height_st(np.asarray(v.s0 + a), np.asarray(t)))
        slack = BOX_MARGIN_M + 0.03 * b  # grade and crown across the box
        corners = np.array(
            [
                [f.cx + sx * b, f.cy + sy * b, zb + z]
                for sx in (-1, 1)
                for sy in (-1, 1)
                for z in (lo - slack, hi + slack)
            ]
        )
        pc = (corners - v.o) @ v.m
        near = 0.05
        front = pc[:, 0] >= near
        if not front.any():
            return None
        pts = [pc[front]]
        for i, j in _EDGES:  # where the box's edges cross the near plane
            if front[i] != front[j]:
                w = (near - pc[i, 0]) / (pc[j, 0] - pc[i, 0])
                pts.append((pc[i] + w * (pc[j] - pc[i]))[None, :])
        q = np.concatenate(pts)
        u = k.cx - k.fx * q[:, 1] / q[:, 0]
        vv = k.cy - k.fy * q[:, 2] / q[:, 0]
        u0, u1 = max(math.floor(u.min()) - 1, 0), min(math.ceil(u.max()) + 2, cfg.width)
        v0, v1 = max(math.floor(vv.min()) - 1, v.top), min(math.ceil(vv.max()) + 2, cfg.height)
        if u0 >= u1 or v0 >= v1:
            return None
        return u0, u1, v0, v1

    def _world_xy(self, v: _View, pix: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World (x, y) of the hits of flat pixel indices (float64)."""
        lam = v.lam.reshape(-1)[pix].astype(np.float64)
        w = self.cfg.width
        dc = np.stack([np.ones(pix.size), -self.xo[pix % w], -self.yo[pix // w]], axis=1) @ v.m.T
        return v.o[0] + lam * dc[:, 0], v.o[1] + lam * dc[:, 1]

    def _st(self, v: _View, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        dx, dy = x - v.cx, y - v.cy
        return v.s0 + dx * v.c + dy * v.sn, -dx * v.sn + dy * v.c

    def world_points(self, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(x, y, z, pixel index) of the pixels of frame k that see the road within range."""
        v = self._view(k)
        pix = np.flatnonzero(v.road)
        x, y = self._world_xy(v, pix)
        lam = v.lam.reshape(-1)[pix].astype(np.float64)
        w = self.cfg.width
        dz = (np.stack([np.ones(pix.size), -self.xo[pix % w], -self.yo[pix // w]], axis=1) @ v.m.T)[:, 2]
        return x, y, v.o[2] + lam * dz, pix

    def _albedo(
        self, v: _View, t: np.ndarray, s_at: Callable[[np.ndarray], np.ndarray]
    ) -> tuple[np.ndarray, np.ndarray]:
        """float32 albedo of the intact road (Surface.road_albedo of road.paint, the same comparisons) and the
        paint mask, for a block of t; s_at(flat indices) gives s where needed (the centre line's dashes)."""
        road = v.surf.road
        at = np.abs(t)
        paint = np.abs(at - np.float32(road.half_width_m - PAINT_WIDTH_M)) < np.float32(PAINT_WIDTH_M / 2)
        centre = np.flatnonzero(at.reshape(-1) < np.float32(PAINT_WIDTH_M / 2))
        if centre.size:
            s_c = s_at(centre)
            paint.reshape(-1)[centre[np.mod(s_c, 12.0) < 3.0]] = True
        alb = np.ones(t.shape, np.float32)
        np.copyto(alb, np.float32(PAINT_ALBEDO), where=paint)
        np.copyto(alb, np.float32(OFF_ROAD_ALBEDO), where=at > np.float32(road.half_width_m + 0.6))
        return alb, paint

    def render(self, k: int) -> np.ndarray:
        """Frame k as a BGR uint8 image."""
        cfg = self.cfg
        h, w = cfg.height, cfg.width
        v = self._view(k)
        top = v.top
        rows = slice(top, h)
        lam = v.lam[rows]
        # texture coordinates relative to a tile corner near the camera, wrapped into the tile (remap's fast path)
        span = TILE * TEXEL_M
        x0, y0 = math.floor(v.o[0] / span) * span, math.floor(v.o[1] / span) * span
        inv = 1.0 / TEXEL_M
        maps = []
        for off, axis in ((v.o[0] - x0, (inv, 0.0, 0.0)), (v.o[1] - y0, (0.0, inv, 0.0))):
            mxy = self._component(v.m, np.array(axis), rows)
            np.multiply(mxy, lam, out=mxy)
            mxy += np.float32(off * inv)
            wrap = mxy * np.float32(1.0 / TILE)
            np.floor(wrap, out=wrap)
            wrap *= np.float32(TILE)
            mxy -= wrap
            maps.append(mxy)
        tex = cv2.remap(self.tex, maps[0], maps[1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
        # route coordinates in the frame linearised at the vehicle: paint and the road's edge
        tan, nrm = np.array([v.c, v.sn, 0.0]), np.array([-v.sn, v.c, 0.0])
        rel = v.o - np.array([v.cx, v.cy, 0.0])
        t = self._component(v.m, nrm, rows)
        np.multiply(t, lam, out=t)
        t += np.float32(rel @ nrm)
        q = v.m.T @ tan
        lam_flat = lam.reshape(-1)

        def s_at(i: np.ndarray) -> np.ndarray:
            r, c = i // w + top, i % w
            return np.float32(v.s0 + rel @ tan) + lam_flat[i] * (q[0] - q[1] * self.xo[c] - q[2] * self.yo[r]).astype(
                np.float32
            )

        alb, _ = self._albedo(v, t, s_at)
        gray = np.empty((h, w), np.float32)
        flat = gray.reshape(-1)
        tex_flat = tex.reshape(-1)
        water_pix = np.zeros(0, np.intp)
        g_f = np.zeros(0)
        if v.feat.size:
            fx, fy = self._xy(v, v.feat)
            alb_f, _, water = v.surf.appearance(fx, fy, self._st(v, fx, fy), v.groups)
            if v.factor is not None:
                alb_f = alb_f * v.factor[v.feat]
            tf = tex_flat[v.feat - top * w].astype(np.float64)
            g_f = 95.0 * alb_f * np.where(alb_f > 1.5, 1.0, tf)
            g_f = np.where(water, 28.0 + 10.0 * tf, g_f)
            water_pix = v.feat[water]
        if v.factor is not None:
            alb *= v.factor.reshape(h, w)[rows]
        np.copyto(tex, np.float32(1.0), where=alb > np.float32(1.5))
        g = gray[rows]
        np.multiply(alb, tex, out=g)
        g *= np.float32(95.0)
        gray[:top] = 0.0
        if v.feat.size:
            flat[v.feat] = g_f
        gray += self.noise[k % 4]
        np.maximum(gray, np.float32(0.0), out=gray)
        road_u8 = cv2.convertScaleAbs(gray)
        sky = (~v.road).view(np.uint8)
        chans = []
        for ch in range(3):
            plane = road_u8.copy()
            cv2.copyTo(self.sky[k % 4][ch], sky, plane)
            if water_pix.size and WATER_TINT_BGR[ch]:
                plane.reshape(-1)[water_pix] = np.clip(flat[water_pix] + WATER_TINT_BGR[ch] + 0.5, 0, 255).astype(
                    np.uint8
                )
            chans.append(plane)
        return cv2.merge(chans)


def render_video(
    surface: Surface, traj: Trajectory, cfg: CameraConfig, path: Path, seed: int, limit: int | None = None
) -> int:
    """Write the video and its sidecar; returns the number of frames."""
    cam = CameraSim(surface, traj, cfg, seed)
    n = cam.n_frames() if limit is None else min(limit, cam.n_frames())
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*"MJPG"), cfg.fps, (cfg.width, cfg.height))
    if not vw.isOpened():
        raise RuntimeError(f"OpenCV cannot write {path} (MJPG)")
    stamps = SidecarWriter(sidecar_path(path), time="relative", clock="device")
    try:
        for k in range(n):
            vw.write(cam.render(k))
            stamps.write(round(cam.frame_time(k) * 1e9))
    finally:
        vw.release()
        stamps.close()
    return n
