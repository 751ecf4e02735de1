"""Vectorisation of an aligned cloud into an M x N height grid (Pan et al., eq. 1-2) and orthoimages.

Cell (i, j) covers ``x0 + i*step <= x < x0 + (i+1)*step`` and ``y0 + j*step <= y < y0 + (j+1)*step``;
``step = (x_max - x_min) / M`` and ``N = floor((y_max - y_min) / step) + 1``. A cell's height is the mean z
of its points, after dropping the points that stand out from their neighbourhood (outliers: a point
deviating from the 3 x 3 median of the cell means by more than ``reject_sigma`` noise sigmas plus the
local relief of that median surface, so steep walls keep their points).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from edge.geometry.errors import EmptyCloudError, GeometryError

_NEIGH8 = np.array([[1.0, 1.0, 1.0], [1.0, 0.0, 1.0], [1.0, 1.0, 1.0]])
MAX_CELLS = 16_000_000


@dataclass
class HeightGrid:
    """A height grid over the aligned X-Y plane; ``height`` is NaN where no point fell."""

    height: np.ndarray  # (M, N) float64, mean z per cell, NaN where empty
    count: np.ndarray  # (M, N) int64, points per cell (after outlier rejection)
    x0: float
    y0: float
    step: float
    rgb: np.ndarray | None = None  # (M, N, 3) uint8 orthoimage, when colours were given
    n_rejected: int = 0  # points dropped as outliers

    @property
    def shape(self) -> tuple[int, int]:
        return (int(self.height.shape[0]), int(self.height.shape[1]))

    @property
    def observed(self) -> np.ndarray:
        return self.count > 0

    def centres(self) -> tuple[np.ndarray, np.ndarray]:
        """Cell-centre coordinates: (x of each row i, y of each column j)."""
        m, n = self.shape
        return self.x0 + (np.arange(m) + 0.5) * self.step, self.y0 + (np.arange(n) + 0.5) * self.step


def _grid_shape(x: np.ndarray, y: np.ndarray, m: int) -> tuple[float, float, float, int]:
    x_min, x_max = float(x.min()), float(x.max())
    y_min, y_max = float(y.min()), float(y.max())
    if x_max <= x_min:
        raise GeometryError("the cloud has no extent along the aligned x axis: cannot choose a grid step")
    step = (x_max - x_min) / m
    n = int(np.floor((y_max - y_min) / step)) + 1
    return x_min, y_min, step, n


def _cell_index(x: np.ndarray, y: np.ndarray, x0: float, y0: float, step: float, m: int, n: int) -> np.ndarray:
    i = np.minimum(((x - x0) / step).astype(np.int64), m - 1)
    j = np.minimum(((y - y0) / step).astype(np.int64), n - 1)
    return i * n + j


def choose_grid_m(x: np.ndarray, y: np.ndarray, *, min_median_count: int = 3, max_m: int = 4096) -> int:
    """The largest M (within a few refinements) for which the median occupied cell holds >= min_median_count."""
    npts = x.shape[0]
    if npts < min_median_count:
        raise EmptyCloudError(f"{npts} points cannot fill a cell with {min_median_count} points")
    x_ext = float(x.max() - x.min())
    y_ext = float(y.max() - y.min())
    if x_ext <= 0:
        raise GeometryError("the cloud has no extent along the aligned x axis: cannot choose a grid step")
    area = x_ext * max(y_ext, x_ext / max_m)
    cell = np.sqrt(min_median_count * area / npts)
    m = int(np.clip(round(x_ext / cell), 1, max_m))

    def median_count(mm: int) -> float:
        x0, y0, step, n = _grid_shape(x, y, mm)
        if mm * n > MAX_CELLS:
            return 0.0
        counts = np.bincount(_cell_index(x, y, x0, y0, step, mm, n), minlength=mm * n)
        return float(np.median(counts[counts > 0]))

    med = median_count(m)
    for _ in range(6):  # multiplicative refinement towards the target
        if med >= min_median_count:
            trial = int(min(max_m, np.floor(m * np.sqrt(med / min_median_count))))
            if trial <= m:
                break
            med_t = median_count(trial)
            if med_t < min_median_count:
                break
            m, med = trial, med_t
        else:
            m = max(1, int(np.floor(m * np.sqrt(max(med, 0.5) / min_median_count))) - 1)
            med = median_count(m)
    while med < min_median_count and m > 1:
        m -= 1
        med = median_count(m)
    return m


def _fill_nan(values: np.ndarray, valid: np.ndarray, iterations: int, min_neighbours: int) -> np.ndarray:
    """Fill invalid cells with the mean of their valid 8-neighbours, growing inwards ``iterations`` times."""
    ok = np.asarray(valid, dtype=bool)
    n_bad = ok.size - int(np.count_nonzero(ok))
    if 8 * n_bad <= ok.size:  # few gaps (or none): visit only them
        out = np.array(values, dtype=np.float64)
        fill_nan_inplace(out, ok, iterations, min_neighbours)
        return out
    out = np.where(ok, values, 0.0)
    for _ in range(iterations):
        s = cv2.filter2D(out, -1, _NEIGH8, borderType=cv2.BORDER_CONSTANT)
        c = cv2.filter2D(ok.astype(np.float64), -1, _NEIGH8, borderType=cv2.BORDER_CONSTANT)
        new = (~ok) & (c >= min_neighbours - 0.5)
        if not new.any():
            break
        out[new] = s[new] / c[new]
        ok = ok | new
    return np.where(ok, out, np.nan)


def fill_nan_inplace(out: np.ndarray, ok: np.ndarray, iterations: int, min_neighbours: int) -> np.ndarray:
    """:func:`_fill_nan` in place on a C-contiguous float64 grid ``out`` (any value where not ``ok``), visiting
    only the invalid cells; returns the flat indices of the cells it filled. The 8 neighbours are summed
    in the row-major order of OpenCV's 3 x 3 ``filter2D`` (invalid ones as 0), so the values are the same."""
    m, n = ok.shape
    w = n + 2
    have = np.zeros((m + 2, w), dtype=np.int8)
    have[1:-1, 1:-1] = ok
    bad = np.flatnonzero(~ok)
    if bad.size == 0:
        return bad
    pad = bad + (bad // n) * 2 + (w + 1)  # flat indices in the padded validity grid
    offsets = np.array([-w - 1, -w, -w + 1, -1, 1, w - 1, w, w + 1])[:, None]
    shifts = np.array([-n - 1, -n, -n + 1, -1, 1, n - 1, n, n + 1])[:, None]
    vflat, hflat = out.reshape(-1), have.reshape(-1)
    done: list[np.ndarray] = []
    for _ in range(iterations):
        nb_ok = hflat[pad + offsets].view(bool)  # (8, k): neighbour valid
        vals = np.where(nb_ok, vflat[np.clip(bad + shifts, 0, vflat.size - 1)], 0.0)
        s = vals[0]
        for k in range(1, 8):
            s = s + vals[k]
        c = np.count_nonzero(nb_ok, axis=0).astype(np.float64)
        new = c >= min_neighbours - 0.5
        if not new.any():
            break
        vflat[bad[new]] = s[new] / c[new]
        hflat[pad[new]] = 1
        done.append(bad[new])
        keep = ~new
        bad, pad = bad[keep], pad[keep]
    vflat[bad] = np.nan
    return np.concatenate(done) if done else bad[:0]


def fill_gaps(height: np.ndarray, observed: np.ndarray, *, iterations: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """Fill small unobserved gaps (cells with >= 3 valued 8-neighbours); returns (height, filled mask)."""
    h = _fill_nan(np.asarray(height, dtype=np.float64), observed & np.isfinite(height), iterations, 3)
    filled = np.isfinite(h) & ~observed
    return h, filled


def vectorise(
    aligned: np.ndarray,
    *,
    m: int | None = None,
    colors: np.ndarray | None = None,
    min_median_count: int = 3,
    reject_sigma: float = 5.0,
) -> tuple[HeightGrid, np.ndarray]:
    """Bin aligned points (N, 3) into an M x N grid of mean heights.

    Returns the grid and, per input point, its flat cell index (``i * N + j``), or -1 for a point
    dropped as an outlier.
    """
    pts = np.asarray(aligned, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3 or pts.shape[0] == 0:
        raise EmptyCloudError(f"vectorise needs an (N>0, 3) array of aligned points; got shape {pts.shape}")
    x, y, z = pts[:, 0], pts[:, 1], pts[:, 2]
    if m is None:
        m = choose_grid_m(x, y, min_median_count=min_median_count)
    if m < 1:
        raise GeometryError(f"grid rows M must be >= 1; got {m}")
    x0, y0, step, n = _grid_shape(x, y, m)
    if m * n > MAX_CELLS:
        raise GeometryError(f"a {m} x {n} grid has more than {MAX_CELLS} cells: choose a smaller M")
    ncell = m * n
    cell = _cell_index(x, y, x0, y0, step, m, n)
    cnt = np.bincount(cell, minlength=ncell).astype(np.float64)
    s = np.bincount(cell, weights=z, minlength=ncell)
    occupied = cnt > 0
    mean = np.full(ncell, np.nan)
    mean[occupied] = s[occupied] / cnt[occupied]

    # outlier rejection against a robust local reference (3 x 3 median of the cell means)
    grid1 = mean.reshape(m, n)
    filled = _fill_nan(grid1, occupied.reshape(m, n), 3, 1)
    filled = np.where(np.isfinite(filled), filled, float(np.nanmedian(grid1)))
    base = float(np.nanmedian(grid1))
    ref = cv2.medianBlur((filled - base).astype(np.float32), 3).astype(np.float64) + base
    k3 = np.ones((3, 3), np.uint8)
    relief = cv2.dilate(ref, k3, borderType=cv2.BORDER_REPLICATE) - cv2.erode(ref, k3, borderType=cv2.BORDER_REPLICATE)
    r = z - ref.reshape(-1)[cell]
    sigma = 1.4826 * float(np.median(np.abs(r))) if r.size else 0.0
    thr = reject_sigma * sigma + relief.reshape(-1)[cell] + 1e-12
    keep = np.abs(r) <= thr
    n_rej = int((~keep).sum())
    if n_rej:
        cell_k = cell[keep]
        cnt = np.bincount(cell_k, minlength=ncell).astype(np.float64)
        s = np.bincount(cell_k, weights=z[keep], minlength=ncell)
        occupied = cnt > 0
        mean = np.full(ncell, np.nan)
        mean[occupied] = s[occupied] / cnt[occupied]
    rgb = None
    if colors is not None:
        col = np.asarray(colors, dtype=np.float64)
        if col.shape != (pts.shape[0], 3):
            raise GeometryError(f"colors must be (N, 3) like the points ({pts.shape[0]}); got {col.shape}")
        ck = cell[keep]
        flat_rgb = np.zeros((ncell, 3), dtype=np.uint8)
        for ch in range(3):
            sc = np.bincount(ck, weights=col[keep, ch], minlength=ncell)
            flat_rgb[occupied, ch] = np.clip(np.rint(sc[occupied] / cnt[occupied]), 0, 255).astype(np.uint8)
        rgb = flat_rgb.reshape(m, n, 3)
    index = np.where(keep, cell, -1)
    grid = HeightGrid(
        height=mean.reshape(m, n),
        count=cnt.astype(np.int64).reshape(m, n),
        x0=x0,
        y0=y0,
        step=step,
        rgb=rgb,
        n_rejected=n_rej,
    )
    return grid, index


def depth_orthoimage(height: np.ndarray, *, lo: float | None = None, hi: float | None = None) -> np.ndarray:
    """An 8-bit depth orthoimage of a height (or depth) grid: 0 = lowest (or ``lo``), 255 = highest; empty = 0."""
    h = np.asarray(height, dtype=np.float64)
    finite = np.isfinite(h)
    out = np.zeros(h.shape, dtype=np.uint8)
    if not finite.any():
        return out
    a = float(h[finite].min()) if lo is None else lo
    b = float(h[finite].max()) if hi is None else hi
    span = b - a if b > a else 1.0
    out[finite] = np.clip(np.rint((h[finite] - a) / span * 255.0), 0, 255).astype(np.uint8)
    return out
