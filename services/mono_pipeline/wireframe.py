"""The wireframe of one ROI (Suresh Kumar et al.): normalisation, gradient, adaptive boundary, wireframe graph.

Z = (D - min) / (max - min + eps) over the ROI's valid cells; G = |grad Z|; B = {G > mu(G) + lambda sigma(G)};
W = (V = B, E = {(u, v): |u - v| < delta and orientation difference < alpha}), the orientation of a node being
the direction of its gradient modulo 180 degrees (an undirected edge direction). Edges are found by comparing
the boundary mask with itself shifted by every offset shorter than delta, so the cost follows the ROI's cells.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

EPS = 1e-6


def normalise(depth: np.ndarray, valid: np.ndarray | None = None) -> np.ndarray:
    """Z = (D - min) / (max - min + eps) over the valid cells (invalid cells 0)."""
    d = depth.astype(np.float32)
    m = np.ones(d.shape, bool) if valid is None else valid
    if not m.any():
        return np.zeros_like(d)
    lo, hi = float(d[m].min()), float(d[m].max())
    z = (d - lo) / (hi - lo + EPS)
    return np.where(m, z, 0.0).astype(np.float32)


def gradient(z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(G, theta): the gradient magnitude |grad Z| and its direction modulo pi."""
    gy, gx = np.gradient(z.astype(np.float32))
    g = np.hypot(gx, gy)
    theta = np.mod(np.arctan2(gy, gx), np.pi)
    return g.astype(np.float32), theta.astype(np.float32)


def boundary(g: np.ndarray, lambda_sigma: float, valid: np.ndarray | None = None) -> np.ndarray:
    """B = {G > mu(G) + lambda sigma(G)} (statistics over the valid cells)."""
    m = np.ones(g.shape, bool) if valid is None else valid
    if not m.any():
        return np.zeros(g.shape, bool)
    vals = g[m]
    thr = float(vals.mean()) + lambda_sigma * float(vals.std())
    return np.asarray((g > thr) & m)


@dataclass
class Wireframe:
    nodes: np.ndarray  # (V, 2) float32 x, y in ROI cells
    edges: np.ndarray  # (E, 2) int32 node indices, i < j
    orientation: np.ndarray  # (V,) float32 radians in [0, pi)

    def edge_lengths(self) -> np.ndarray:
        return np.asarray(np.linalg.norm(self.nodes[self.edges[:, 0]] - self.nodes[self.edges[:, 1]], axis=1))

    def edge_angle_diffs(self) -> np.ndarray:
        d = np.abs(self.orientation[self.edges[:, 0]] - self.orientation[self.edges[:, 1]])
        return np.asarray(np.minimum(d, np.pi - d))


def _offsets(delta: float) -> list[tuple[int, int]]:
    """Half of the integer offsets (dy, dx) with 0 < |o| < delta (the other half is their negation)."""
    r = math.ceil(delta)
    out = []
    for dy in range(0, r + 1):
        for dx in range(-r, r + 1):
            if (dy == 0 and dx <= 0) or dx * dx + dy * dy >= delta * delta:
                continue
            out.append((dy, dx))
    return out


def wireframe_graph(b: np.ndarray, theta: np.ndarray, delta: float, alpha_rad: float) -> Wireframe:
    """The graph on the boundary cells: edges between cells closer than delta with orientations within alpha."""
    h, w = b.shape
    index = np.full((h, w), -1, np.int32)
    ys, xs = np.nonzero(b)
    index[ys, xs] = np.arange(ys.size, dtype=np.int32)
    pairs = []
    for dy, dx in _offsets(delta):
        # cell (y, x) and (y + dy, x + dx)
        ya, yb = slice(0, h - dy), slice(dy, h)
        xa, xb = (slice(0, w - dx), slice(dx, w)) if dx >= 0 else (slice(-dx, w), slice(0, w + dx))
        both = b[ya, xa] & b[yb, xb]
        if not both.any():
            continue
        d = np.abs(theta[ya, xa] - theta[yb, xb])
        both &= np.minimum(d, np.pi - d) < alpha_rad
        ia, ib = index[ya, xa][both], index[yb, xb][both]
        pairs.append(np.column_stack([np.minimum(ia, ib), np.maximum(ia, ib)]))
    edges = np.concatenate(pairs).astype(np.int32) if pairs else np.zeros((0, 2), np.int32)
    nodes = np.column_stack([xs, ys]).astype(np.float32)
    return Wireframe(nodes, edges, theta[ys, xs].astype(np.float32))


def build(
    depth: np.ndarray, valid: np.ndarray | None, lambda_sigma: float, delta: float, alpha_deg: float
) -> tuple[np.ndarray, np.ndarray, Wireframe]:
    """(Z, B, W) of one ROI's depth map."""
    z = normalise(depth, valid)
    g, theta = gradient(z)
    b = boundary(g, lambda_sigma, valid)
    return z, b, wireframe_graph(b, theta, delta, math.radians(alpha_deg))
