"""Rays against the procedural surface, with occlusion, in batches.

1. Every descending ray meets the intact road (grade and crown): start on the plane through the ground under
   its origin, then secant steps on f(r) = ray_z(r) - base(r). (s, t) come from one nearest-sample query;
   later steps move them along that sample's tangent frame, exact on the 0.25 m route samples.
2. A ray whose path between z = base + max_raise and z = base - max_depth passes near a feature (pothole or
   distractor with a height) is marched: N samples along that stretch, the first one below the surface, then
   bisection. So a near rim shadows the interior, and a far wall stops the ray.
3. Roughness (mm scale) is added by two fixed-point steps.
Returns the range along each ray (NaN where nothing is hit).
"""

from __future__ import annotations

import numpy as np

from tools.sim.surface import Surface

MARCH_STEPS = 48
BISECT_STEPS = 7
MIN_DESCENT = 0.004  # |dz| of a unit ray below which it never meets the road


class _Frame:
    """Route coordinates of points near a set of reference points, by the reference's tangent frame."""

    def __init__(self, surface: Surface, x: np.ndarray, y: np.ndarray) -> None:
        road = surface.road
        pts = np.stack([x, y], axis=1)
        _, idx = road._tree.query(pts, workers=1)
        self.road = road
        self.x0 = road.xy[idx, 0]
        self.y0 = road.xy[idx, 1]
        self.s0 = road.s[idx]
        self.c = np.cos(road.psi[idx])
        self.sn = np.sin(road.psi[idx])

    def base(self, x: np.ndarray, y: np.ndarray, sel: np.ndarray | slice = slice(None)) -> np.ndarray:
        dx = x - self.x0[sel]
        dy = y - self.y0[sel]
        s = self.s0[sel] + dx * self.c[sel] + dy * self.sn[sel]
        t = -dx * self.sn[sel] + dy * self.c[sel]
        return self.road.base_height_st(s, t)


def cast(
    surface: Surface,
    o: np.ndarray,
    d: np.ndarray,
    features: list | None = None,
    roughness: bool = True,
) -> np.ndarray:
    """(N,) range along unit rays d from origins o (world ENU, metres), NaN for no hit."""
    n = o.shape[0]
    r = np.full(n, np.nan)
    down = d[:, 2] < -MIN_DESCENT
    idx = np.flatnonzero(down)
    if idx.size == 0:
        return r
    oo, dd = o[idx], d[idx]
    fr = _Frame(surface, oo[:, 0], oo[:, 1])
    zg = fr.base(oo[:, 0], oo[:, 1])
    r0 = (oo[:, 2] - zg) / -dd[:, 2]

    def f(rr: np.ndarray, sel: np.ndarray | slice = slice(None)) -> np.ndarray:
        p = oo[sel] + rr[:, None] * dd[sel]
        return p[:, 2] - fr.base(p[:, 0], p[:, 1], sel)

    # secant on the intact road
    r1 = r0 * 1.02 + 0.01
    f0, f1 = f(r0), f(r1)
    for _ in range(4):
        den = f1 - f0
        safe = np.abs(den) > 1e-12
        r2 = np.where(safe, r1 - f1 * (r1 - r0) / np.where(safe, den, 1.0), r1)
        r2 = np.clip(r2, 0.0, 1e4)
        r0, f0, r1 = r1, f1, r2
        f1 = f(r1)
    rb = r1
    ok = np.isfinite(rb) & (rb > 0) & (rb < 1e4)

    # march near features
    lo_h = surface.max_raise_m
    hi_h = surface.max_depth_m
    dz = -dd[:, 2]
    r_lo = np.maximum(rb - lo_h / dz * 1.2, 0.0)
    r_hi = rb + hi_h / dz * 1.2
    feats = (
        features
        if features is not None
        else surface.potholes + [x for x in surface.distractors if x.spec.height_m != 0.0]
    )
    march = np.zeros(idx.size, dtype=bool)
    if feats:
        plo = oo[:, :2] + r_lo[:, None] * dd[:, :2]
        phi = oo[:, :2] + r_hi[:, None] * dd[:, :2]
        seg = phi - plo
        seg2 = np.maximum((seg**2).sum(axis=1), 1e-12)
        for ft in feats:
            cxy = np.array([ft.cx, ft.cy])
            u = np.clip(((cxy - plo) * seg).sum(axis=1) / seg2, 0.0, 1.0)
            dist2 = ((plo + u[:, None] * seg - cxy) ** 2).sum(axis=1)
            march |= dist2 < (ft.bound_m + 0.02) ** 2
    march &= ok
    rr = rb.copy()
    mi = np.flatnonzero(march)
    if mi.size:
        rr[mi] = _march(surface, fr, oo, dd, mi, r_lo[mi], r_hi[mi])
    # roughness: fixed-point steps along the ray
    for _ in range(2 if roughness else 0):
        p = oo + rr[:, None] * dd
        rough = surface.road.roughness(p[:, 0], p[:, 1])
        feat_h = np.zeros(idx.size)
        if mi.size:
            feat_h[mi] = surface.feature_height(p[mi, 0], p[mi, 1])
        g = p[:, 2] - (fr.base(p[:, 0], p[:, 1]) + feat_h + rough)
        rr = rr + g / dz
    r[idx] = np.where(ok, rr, np.nan)
    return r


def _march(surface: Surface, fr: _Frame, oo: np.ndarray, dd: np.ndarray, mi: np.ndarray,
           r_lo: np.ndarray, r_hi: np.ndarray) -> np.ndarray:  # fmt: skip
    k = np.linspace(0.0, 1.0, MARCH_STEPS)
    rs = r_lo[:, None] + (r_hi - r_lo)[:, None] * k[None, :]  # (M, K)
    o = oo[mi][:, None, :]
    d = dd[mi][:, None, :]
    p = o + rs[..., None] * d
    sel = np.repeat(mi, MARCH_STEPS)
    px, py = p[..., 0].ravel(), p[..., 1].ravel()
    h = fr.base(px, py, sel) + surface.feature_height(px, py)
    below = (p[..., 2].ravel() - h).reshape(rs.shape) < 0
    first = np.where(below.any(axis=1), below.argmax(axis=1), MARCH_STEPS - 1)
    first = np.maximum(first, 1)
    rows = np.arange(mi.size)
    a = rs[rows, first - 1]
    b = rs[rows, first]
    for _ in range(BISECT_STEPS):
        m = (a + b) / 2
        q = oo[mi] + m[:, None] * dd[mi]
        hm = fr.base(q[:, 0], q[:, 1], mi) + surface.feature_height(q[:, 0], q[:, 1])
        under = q[:, 2] < hm
        b = np.where(under, m, b)
        a = np.where(under, a, m)
    return (a + b) / 2
