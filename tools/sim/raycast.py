"""Rays against the procedural surface, with occlusion, in batches.

1. Every descending ray meets the intact road (grade and crown) analytically: the crown is the lower of two
   planes in the route frame of the sample nearest the ray's origin, so the hit is where the ray has gone
   below both (one KD-tree query per distinct origin: a LiDAR firing sequence or a camera frame shares one).
2. Features (potholes, distractors with a height) are found per ray by its horizontal path between
   z = base + the feature's raise and z = base - its depth (a box test, then the exact chord of the feature's
   bounding circle). A ray whose plane hit lies off every feature it passes over, with no raised feature
   among them, hits the plane (the surface is never above the intact road there). The others are marched:
   samples every MARCH_STEP_M (horizontal) along that stretch, evaluating only the features the ray passes,
   the first one below the surface, then bisection. So a near rim shadows the interior, a far wall stops the
   ray and a raised feature is met before its base.
3. Roughness (mm scale) is added by two Newton steps along the ray.
Returns the range along each ray (NaN where nothing is hit).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tools.sim.distractors import Distractor
from tools.sim.potholes import Pothole
from tools.sim.road import Road
from tools.sim.surface import Groups, Surface

MARCH_STEP_M = 0.015  # horizontal spacing of the march samples
MARCH_MIN, MARCH_MAX = 4, 128
BISECT_STEPS = 7
MIN_DESCENT = 0.004  # |dz| of a unit ray below which it never meets the road
BAND_MARGIN_M = 0.01  # above and below a feature's height range (as Surface.max_raise_m / max_depth_m)
CIRCLE_PAD_M = 0.02
SMOOTH_FACTOR = 3.0  # fixed-point steps where the feature's slope along the ray is below a third of its descent
FIXED_POINT_STEPS = 5  # the error shrinks by that third (or better) each step


class _Frame:
    """The route's tangent frame at the sample nearest each ray's origin (one tree query per distinct origin)."""

    def __init__(self, surface: Surface, x: np.ndarray, y: np.ndarray) -> None:
        road = surface.road
        new = np.ones(x.size, dtype=bool)
        new[1:] = (x[1:] != x[:-1]) | (y[1:] != y[:-1])
        first = np.flatnonzero(new)
        _, iu = road._tree.query(np.stack([x[first], y[first]], axis=1), workers=1)
        idx = np.asarray(iu)[np.cumsum(new) - 1]
        self.road: Road = road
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

    def plane_hit(self, o: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(range to the intact road or inf, the ray's descent per metre relative to the road, a lower bound)."""
        spec = self.road.spec
        g, cs = spec.grade, spec.cross_slope
        dx, dy = o[:, 0] - self.x0, o[:, 1] - self.y0
        so = self.s0 + dx * self.c + dy * self.sn
        to = -dx * self.sn + dy * self.c
        da = d[:, 0] * self.c + d[:, 1] * self.sn
        dt = -d[:, 0] * self.sn + d[:, 1] * self.c
        lam = np.zeros(o.shape[0])
        desc = np.full(o.shape[0], np.inf)
        with np.errstate(divide="ignore", invalid="ignore"):
            for sign in (1.0, -1.0):  # base = min over the two planes g s -/+ cs t
                num = g * so - sign * cs * to - o[:, 2]
                den = d[:, 2] - g * da + sign * cs * dt
                li = np.where(num >= 0, 0.0, np.where(den < 0, num / den, np.inf))
                lam = np.maximum(lam, li)
                desc = np.minimum(desc, -den)
        return lam, np.maximum(desc, 1e-4)


@dataclass
class CastResult:
    r: np.ndarray  # (N,) range along each ray, NaN for no hit
    marched: np.ndarray  # (N,) True where the ray was marched (its hit may lie on a feature)


def _band(f: Pothole | Distractor) -> tuple[float, float, bool]:
    """(raise, depth) margins of a feature's height range around the intact road, and whether it is raised."""
    if isinstance(f, Pothole):
        return BAND_MARGIN_M, f.spec.depth_m + BAND_MARGIN_M, False
    h = f.spec.height_m
    return max(h, 0.0) + BAND_MARGIN_M, max(-h, 0.0) + BAND_MARGIN_M, h > 0


def max_slope(f: Pothole | Distractor) -> float:
    """The steepest slope of a feature's surface (inf: walls), for choosing fixed-point steps over a march."""
    if isinstance(f, Distractor):
        h = abs(f.spec.height_m)
        if f.spec.kind == "speed_hump":
            return h * math.pi / f.spec.length_m
        if f.spec.kind == "rut":
            return max(h * math.pi / f.spec.width_m, h / 1.0)
    return math.inf


def _ragged(starts: np.ndarray, lens: np.ndarray) -> np.ndarray:
    """Concatenated ranges starts[i] .. starts[i] + lens[i] - 1."""
    tot = int(lens.sum())
    if tot == 0:
        return np.zeros(0, dtype=np.intp)
    return np.arange(tot, dtype=np.intp) + np.repeat(starts - np.cumsum(lens) + lens, lens)


def _roughness(road: Road, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """road.roughness (within 1e-6 m): the phases of a local origin in float64, the sinusoids in float32."""
    if x.size == 0:
        return np.zeros(0)
    x0, y0 = math.floor(float(x[0])), math.floor(float(y[0]))
    dx = (x - x0).astype(np.float32)
    dy = (y - y0).astype(np.float32)
    out = np.zeros(x.size, dtype=np.float32)
    for kx, ky, ph, a in zip(road._kx, road._ky, road._ph, road._amp, strict=True):
        phase = math.fmod(float(ph) + float(kx) * x0 + float(ky) * y0, 2 * math.pi)
        arg = np.float32(kx) * dx + np.float32(ky) * dy + np.float32(phase)
        out += np.float32(a) * np.sin(arg)
    return out.astype(np.float64)


def cast(
    surface: Surface,
    o: np.ndarray,
    d: np.ndarray,
    features: list | None = None,
    roughness: bool = True,
    max_range: float = math.inf,
    march_step_m: float = MARCH_STEP_M,
    march_max: int = MARCH_MAX,
) -> np.ndarray:
    """(N,) range along unit rays d from origins o (world ENU, metres), NaN for no hit (or beyond max_range).

    march_step_m: horizontal spacing of the march samples near features, at most march_max samples a ray."""
    return cast_rays(surface, o, d, features, roughness, max_range, march_step_m, march_max).r


def cast_rays(
    surface: Surface,
    o: np.ndarray,
    d: np.ndarray,
    features: list | None = None,
    roughness: bool = True,
    max_range: float = math.inf,
    march_step_m: float = MARCH_STEP_M,
    march_max: int = MARCH_MAX,
    fixed_point_steps: int = FIXED_POINT_STEPS,
) -> CastResult:
    """As cast, also saying which rays were marched (or stepped) near a feature."""
    n = o.shape[0]
    r = np.full(n, np.nan)
    marched = np.zeros(n, dtype=bool)
    idx = np.flatnonzero(d[:, 2] < -MIN_DESCENT)
    if idx.size == 0:
        return CastResult(r, marched)
    oo, dd = o[idx], d[idx]
    fr = _Frame(surface, oo[:, 0], oo[:, 1])
    rb, desc = fr.plane_hit(oo, dd)
    ok = np.isfinite(rb) & (rb < min(1e4, max_range + 1.0))
    feats = features if features is not None else surface.height_features
    rr = rb.copy()
    mi, (lo, groups, hi, smooth) = _candidates(surface, fr, oo, dd, rb, desc, ok, feats)
    if mi.size:
        sm = np.flatnonzero(smooth)
        mr = np.flatnonzero(~smooth)
        if mr.size:
            rr[mi[mr]] = _march(
                surface, fr, oo, dd, mi[mr], (lo[mr], _subset(groups, mr, mi.size), hi[mr]), march_step_m, march_max
            )
        if sm.size:
            rr[mi[sm]] = _fixed_point(
                surface, fr, oo, dd, mi[sm], rb, desc, _subset(groups, sm, mi.size), fixed_point_steps
            )
    okx = np.flatnonzero(ok)
    in_ok = np.full(idx.size, -1, dtype=np.intp)
    in_ok[okx] = np.arange(okx.size)
    mk = in_ok[mi]  # the marched rays among the ok ones (every marched ray is ok)
    for _ in range(2 if roughness else 0):  # Newton steps on roughness (and the feature under the hit)
        p = oo[okx] + rr[okx, None] * dd[okx]
        g = p[:, 2] - fr.base(p[:, 0], p[:, 1], okx) - _roughness(surface.road, p[:, 0], p[:, 1])
        if mi.size:
            g[mk] -= surface.feature_height(p[mk, 0], p[mk, 1], groups)
        rr[okx] += g / desc[okx]
    r[idx] = np.where(ok & (rr <= max_range), rr, np.nan)
    marched[idx[mi]] = True
    return CastResult(r, marched)


Bounds = tuple[np.ndarray, Groups, np.ndarray, np.ndarray]


def _candidates(
    surface: Surface,
    fr: _Frame,
    oo: np.ndarray,
    dd: np.ndarray,
    rb: np.ndarray,
    desc: np.ndarray,
    ok: np.ndarray,
    feats: list,
) -> tuple[np.ndarray, Bounds]:
    """The rays that may meet a feature (indices), their [lo, hi] march ranges, per-feature groups (indices
    among those rays) and whether every feature a ray passes is smooth enough for fixed-point steps there."""
    empty: tuple[np.ndarray, Bounds] = (
        np.zeros(0, dtype=np.intp),
        (np.zeros(0), [], np.zeros(0), np.zeros(0, dtype=bool)),
    )
    oki = np.flatnonzero(ok)
    if not feats or oki.size == 0:
        return empty
    bands = [_band(f) for f in feats]
    slopes = [max_slope(f) for f in feats]
    up_max = max(b[0] for b in bands)
    dn_max = max(b[1] for b in bands)
    ox, oy, dx, dy = oo[oki, 0], oo[oki, 1], dd[oki, 0], dd[oki, 1]
    rbk, dk = rb[oki], desc[oki]
    l_lo, l_hi = rbk - up_max / dk, rbk + dn_max / dk
    xa, xb = ox + l_lo * dx, ox + l_hi * dx
    ya, yb = oy + l_lo * dy, oy + l_hi * dy
    xmin, xmax = np.minimum(xa, xb), np.maximum(xa, xb)
    ymin, ymax = np.minimum(ya, yb), np.maximum(ya, yb)
    pr, pf, plo, phi, praise, psmooth = [], [], [], [], [], []
    for fi, f in enumerate(feats):
        rad = f.bound_m + CIRCLE_PAD_M
        c = np.flatnonzero((xmax > f.cx - rad) & (xmin < f.cx + rad) & (ymax > f.cy - rad) & (ymin < f.cy + rad))
        if c.size == 0:
            continue
        ex, ey, ux, uy = ox[c] - f.cx, oy[c] - f.cy, dx[c], dy[c]
        qa = np.maximum(ux * ux + uy * uy, 1e-12)
        qb = ex * ux + ey * uy
        disc = qb * qb - qa * (ex * ex + ey * ey - rad * rad)
        sq = np.sqrt(np.maximum(disc, 0.0))
        up, dn, is_raised = bands[fi]
        lo = np.maximum(rbk[c] - up / dk[c], (-qb - sq) / qa)
        hi = np.minimum(rbk[c] + dn / dk[c], (-qb + sq) / qa)
        keep = (disc > 0) & (lo < hi)
        if not keep.any():
            continue
        pr.append(oki[c[keep]])
        pf.append(np.full(int(keep.sum()), fi))
        plo.append(lo[keep])
        phi.append(hi[keep])
        praise.append(np.full(int(keep.sum()), is_raised))
        psmooth.append(slopes[fi] * np.hypot(ux[keep], uy[keep]) * SMOOTH_FACTOR < dk[c[keep]])
    if not pr:
        return empty
    ray, fid, lo_p, hi_p, rz_p, sm_p = (np.concatenate(a) for a in (pr, pf, plo, phi, praise, psmooth))
    has = np.zeros(oo.shape[0], dtype=bool)
    has[ray] = True
    cand = np.flatnonzero(has)
    loc = np.full(oo.shape[0], -1, dtype=np.intp)
    loc[cand] = np.arange(cand.size)
    lc = loc[ray]
    lo = np.full(cand.size, np.inf)
    hi = np.full(cand.size, -np.inf)
    np.minimum.at(lo, lc, lo_p)
    np.maximum.at(hi, lc, hi_p)
    raised = np.zeros(cand.size, dtype=bool)
    raised[lc[rz_p]] = True
    smooth = np.ones(cand.size, dtype=bool)
    smooth[lc[~sm_p]] = False
    order = np.argsort(fid, kind="stable")
    lc_sorted, fid_sorted = lc[order], fid[order]
    cuts = np.searchsorted(fid_sorted, np.arange(len(feats) + 1))
    cgroups: Groups = [(feats[k], lc_sorted[cuts[k] : cuts[k + 1]]) for k in range(len(feats)) if cuts[k + 1] > cuts[k]]
    # a ray whose plane hit is off every feature (and none raised) hits the plane
    rbc = rb[cand]
    pb = oo[cand] + rbc[:, None] * dd[cand]
    fh0 = surface.feature_height(pb[:, 0], pb[:, 1], cgroups)
    need = raised | (fh0 != 0.0)
    if not need.any():
        return empty
    lo = np.where(raised, lo, rbc)
    hi = np.maximum(hi, rbc * (1 + 1e-9) + 1e-4)
    mloc = np.full(cand.size, -1, dtype=np.intp)
    mloc[need] = np.arange(int(need.sum()))
    groups: Groups = []
    for f, g in cgroups:
        m = mloc[g]
        m = m[m >= 0]
        if m.size:
            groups.append((f, m))
    return cand[need], (lo[need], groups, hi[need], smooth[need])


def _subset(groups: Groups, sub: np.ndarray, n: int) -> Groups:
    """groups (indices among n rays) as indices among the rays sub (sorted)."""
    pos = np.full(n, -1, dtype=np.intp)
    pos[sub] = np.arange(sub.size)
    out: Groups = []
    for f, g in groups:
        m = pos[g]
        m = m[m >= 0]
        if m.size:
            out.append((f, m))
    return out


def _fixed_point(
    surface: Surface,
    fr: _Frame,
    oo: np.ndarray,
    dd: np.ndarray,
    fi: np.ndarray,
    rb: np.ndarray,
    desc: np.ndarray,
    groups: Groups,
    steps: int,
) -> np.ndarray:
    """Newton-like steps from the plane hit on a smooth feature (its slope along the ray well below the descent)."""
    o, d, de = oo[fi], dd[fi], desc[fi]
    r = rb[fi].copy()
    for _ in range(steps):
        p = o + r[:, None] * d
        r += (p[:, 2] - fr.base(p[:, 0], p[:, 1], fi) - surface.feature_height(p[:, 0], p[:, 1], groups)) / de
    return r


def _march(
    surface: Surface,
    fr: _Frame,
    oo: np.ndarray,
    dd: np.ndarray,
    mi: np.ndarray,
    bounds: tuple[np.ndarray, Groups, np.ndarray],
    step_m: float,
    k_max: int,
) -> np.ndarray:
    lo, groups, hi = bounds
    o, d = oo[mi], dd[mi]
    horiz = np.hypot(d[:, 0], d[:, 1])
    k = np.clip(np.ceil((hi - lo) * horiz / step_m).astype(np.intp) + 1, MARCH_MIN, k_max)
    starts = np.cumsum(k) - k
    ray = np.repeat(np.arange(mi.size), k)
    j = np.arange(ray.size) - starts[ray]
    rs = lo[ray] + (hi - lo)[ray] * (j / (k[ray] - 1))
    px = o[ray, 0] + rs * d[ray, 0]
    py = o[ray, 1] + rs * d[ray, 1]
    pz = o[ray, 2] + rs * d[ray, 2]
    sgroups: Groups = [(f, _ragged(starts[g], k[g])) for f, g in groups]
    h = fr.base(px, py, mi[ray]) + surface.feature_height(px, py, sgroups)
    below = pz < h
    first = np.minimum.reduceat(np.where(below, j, k_max + 1), starts)
    first = np.maximum(np.where(first > k - 1, k - 1, first), 1)
    a = rs[starts + first - 1]
    b = rs[starts + first]
    for _ in range(BISECT_STEPS):
        m = (a + b) / 2
        q = o + m[:, None] * d
        hm = fr.base(q[:, 0], q[:, 1], mi) + surface.feature_height(q[:, 0], q[:, 1], groups)
        under = q[:, 2] < hm
        b = np.where(under, m, b)
        a = np.where(under, a, m)
    return (a + b) / 2
