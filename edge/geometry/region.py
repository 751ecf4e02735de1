"""Seeds and region growing on a depth grid (depth = distance below the road plane, NaN = unknown).

A region grows from its seed over 4-connected cells while the depth stays above ``threshold``
(Pan et al. grow from the lowest point until the distance to the plane vanishes). Several seeds -
every local depth maximum deeper than ``seed_depth`` - give several potholes in one grid; seeds that
grow into the same region give one pothole.
"""

from __future__ import annotations

import cv2
import numpy as np
from scipy import ndimage

from edge.geometry.errors import GeometryError

FOUR = ndimage.generate_binary_structure(2, 1)


def _smoothed(depth: np.ndarray, weights: np.ndarray | None, size: int, fill: float) -> np.ndarray:
    d = np.asarray(depth, dtype=np.float64)
    valid = np.isfinite(d)
    if weights is None:
        w = valid.astype(np.float64)
        dw = np.where(valid, d, 0.0)
    else:
        w = np.where(valid, np.asarray(weights, dtype=np.float64), 0.0)
        dw = np.where(valid, d, 0.0) * w
    num = cv2.boxFilter(dw, -1, (size, size), normalize=False, borderType=cv2.BORDER_CONSTANT)
    den = cv2.boxFilter(w, -1, (size, size), normalize=False, borderType=cv2.BORDER_CONSTANT)
    out = np.full(d.shape, fill)
    np.divide(num, den, out=out, where=(den > 0) & valid)
    return out


def smooth_depth(depth: np.ndarray, weights: np.ndarray | None = None, *, size: int = 3) -> np.ndarray:
    """Normalised box smoothing of a depth grid (NaN cells carry no weight; result NaN where no support)."""
    return _smoothed(depth, weights, size, np.nan)


def find_seeds(depth: np.ndarray, *, seed_depth: float, weights: np.ndarray | None = None) -> list[tuple[int, int]]:
    """Local maxima of the (3 x 3 smoothed) depth deeper than ``seed_depth``, deepest first."""
    d = np.asarray(depth, dtype=np.float64)
    if d.ndim != 2:
        raise GeometryError(f"depth grid must be 2-D; got shape {d.shape}")
    valid = np.isfinite(d)
    if weights is None:
        w = valid.astype(np.float64)
    else:
        w = np.zeros(d.shape)
        np.copyto(w, np.asarray(weights, dtype=np.float64), where=valid)
    return seeds_weighted(d, w, seed_depth=seed_depth, valid=valid)


def seeds_weighted(
    depth: np.ndarray, w: np.ndarray, *, seed_depth: float, valid: np.ndarray | None = None
) -> list[tuple[int, int]]:
    """:func:`find_seeds` with C-contiguous float64 weights ``w`` already 0 wherever the depth is not finite
    (``w`` is used as scratch space: its content is lost)."""
    d = depth
    ok = np.isfinite(d) if valid is None else valid
    dw = np.zeros(d.shape)
    np.multiply(d, w, out=dw, where=ok)
    den = cv2.boxFilter(w, -1, (3, 3), normalize=False, borderType=cv2.BORDER_CONSTANT)
    num = cv2.boxFilter(dw, -1, (3, 3), dst=w, normalize=False, borderType=cv2.BORDER_CONSTANT)  # w: scratch
    ok = ok & (den > 0)
    filled = np.divide(num, den, out=num, where=ok)  # the smoothed depth, -inf where it has no support
    np.copyto(filled, -np.inf, where=~ok)
    # 3 x 3 maximum with a -inf border (OpenCV's default dilate border is the type's lowest value)
    neigh_max = cv2.dilate(filled, np.ones((3, 3), np.uint8), dst=dw)
    cand = filled > seed_depth
    cand &= filled >= neigh_max
    flat = np.flatnonzero(cand)
    ii, jj = np.divmod(flat, d.shape[1])
    order = np.argsort(-filled.reshape(-1)[flat], kind="stable")
    return [(int(ii[k]), int(jj[k])) for k in order]


def grow_region(depth: np.ndarray, seed: tuple[int, int], *, threshold: float) -> np.ndarray:
    """Cells 4-connected to ``seed`` whose depth exceeds ``threshold`` (empty if the seed itself does not)."""
    d = np.asarray(depth, dtype=np.float64)
    i, j = seed
    if not (0 <= i < d.shape[0] and 0 <= j < d.shape[1]):
        raise GeometryError(f"seed {seed} lies outside the {d.shape} grid")
    above = np.isfinite(d) & (d > threshold)
    if not above[i, j]:
        return np.zeros(d.shape, dtype=bool)
    labels, _ = ndimage.label(above, structure=FOUR)
    return np.asarray(labels == labels[i, j])


def grow_regions(
    depth: np.ndarray, seeds: list[tuple[int, int]], *, threshold: float, min_cells: int = 1
) -> list[tuple[tuple[int, int], np.ndarray]]:
    """One region per distinct grown component (in seed order), each as (seed, mask)."""
    d = np.asarray(depth, dtype=np.float64)
    above = d > threshold  # NaN compares False
    labels = np.empty(d.shape, dtype=np.intp)  # np.bincount's own type: no converted copy
    ndimage.label(above, structure=FOUR, output=labels)
    out: list[tuple[tuple[int, int], np.ndarray]] = []
    seen: set[int] = set()
    sizes = np.bincount(labels.ravel())
    for seed in seeds:
        lab = int(labels[seed])
        if lab == 0 or lab in seen or sizes[lab] < min_cells:
            continue
        seen.add(lab)
        out.append((seed, np.asarray(labels == lab)))
    return out


CROSS = np.array([[0, 1, 0], [1, 1, 1], [0, 1, 0]], np.uint8)


def open_region(mask: np.ndarray, seed: tuple[int, int] | None = None) -> np.ndarray:
    """The region without its one-cell spurs: a morphological opening with the 4-neighbour cross (what is
    thinner than three cells goes: a growth that leaked along a noise path, a rut's edge), then the
    4-connected part that holds ``seed`` (default: the largest). Empty when nothing survives."""
    m = np.asarray(mask, dtype=bool)
    opened = cv2.morphologyEx(m.astype(np.uint8), cv2.MORPH_OPEN, CROSS, borderType=cv2.BORDER_CONSTANT, borderValue=0)
    n, labels = cv2.connectedComponents(opened, connectivity=4)
    if n <= 1:
        return np.zeros(m.shape, bool)
    if seed is not None and labels[seed] > 0:
        keep = int(labels[seed])
    else:
        keep = 1 + int(np.argmax(np.bincount(labels.ravel())[1:]))
    return np.asarray(labels == keep)
