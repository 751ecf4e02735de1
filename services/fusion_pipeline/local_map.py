"""The rolling local map: road points accumulated in the odometry frame as per-cell sums, never a point list.

Cells of ``cell_m`` (5 cm) are grouped in square tiles of ``TILE`` x ``TILE`` cells held in a dict by tile index, so
the map follows the vehicle anywhere in the plane (curves, turns) and costs memory only where it has seen road. Each
cell holds (count, sum z, sum z^2, sum intensity); a sweep is added with one ``np.bincount`` per sum over the cells
it occupies, then those cells are added into their tiles. Tiles farther than the map length from the vehicle are
dropped, unless a detection job still to run needs them (``evict``'s ``hold``). ``window`` gives a dense block of
cells for the detector: count (the observed mask is count > 0), mean height, its standard deviation and the mean
return intensity (what the surface is made of: metal grates and covers return brighter than asphalt).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

TILE = 128


@dataclass
class Tile:
    count: np.ndarray  # (TILE, TILE) int32
    sum_z: np.ndarray  # float64
    sum_z2: np.ndarray
    sum_i: np.ndarray
    newest_ns: int = 0


@dataclass
class Window:
    """A dense block of cells: rows along odometry x, columns along y; cell (i, j) spans x0 + i*step ..."""

    count: np.ndarray
    mean: np.ndarray  # NaN where count == 0
    std: np.ndarray
    intensity: np.ndarray  # mean return intensity; NaN where count == 0
    x0: float
    y0: float
    step: float
    newest_ns: int

    @property
    def observed(self) -> np.ndarray:
        return self.count > 0


class LocalMap:
    def __init__(self, cell_m: float = 0.05, length_m: float = 40.0) -> None:
        if not (cell_m > 0 and length_m > 0):
            raise ValueError(f"cell_m and length_m must be positive; got {cell_m}, {length_m}")
        self.cell = cell_m
        self.length = length_m
        self.tiles: dict[tuple[int, int], Tile] = {}
        self.points = 0

    def add(
        self, x: np.ndarray, y: np.ndarray, z: np.ndarray, stamp_ns: int = 0, intensity: np.ndarray | None = None
    ) -> int:
        """Accumulate points (odometry frame) and their return intensities (0 when not given); returns how many
        were added."""
        if x.size == 0:
            return 0
        ix = np.floor(x / self.cell).astype(np.int64)
        iy = np.floor(y / self.cell).astype(np.int64)
        ix0, iy0 = int(ix.min()), int(iy.min())
        nx, ny = int(ix.max()) - ix0 + 1, int(iy.max()) - iy0 + 1
        key = (ix - ix0) * ny + (iy - iy0)
        # the sums per occupied cell (a sweep touches ~5 % of its bounding box), each a bincount in point order
        # (the same sums, bit for bit, as over the whole box), then added into the tiles those cells lie in
        occupied = np.zeros(nx * ny, bool)
        occupied[key] = True
        nz = np.flatnonzero(occupied)  # the occupied cells, in box order
        lut = np.empty(nx * ny, np.int64)
        lut[nz] = np.arange(nz.size)
        ck = lut[key]
        c_nz = np.bincount(ck, minlength=nz.size).astype(np.int32)
        sz = np.bincount(ck, weights=z, minlength=nz.size)
        sz2 = np.bincount(ck, weights=z * z, minlength=nz.size)
        si = (
            np.bincount(ck, weights=np.asarray(intensity, dtype=np.float64), minlength=nz.size)
            if intensity is not None
            else np.zeros(nz.size)
        )
        sums = (sz, sz2, si)
        gx, gy = np.divmod(nz, ny)
        gx += ix0
        gy += iy0
        tx, ty = gx // TILE, gy // TILE
        local = (gx - tx * TILE) * TILE + (gy - ty * TILE)
        tx0, ty0 = int(tx.min()), int(ty.min())
        nty = int(ty.max()) - ty0 + 1
        tkey = (tx - tx0) * nty + (ty - ty0)
        if int(tkey.max()) < np.iinfo(np.int16).max:
            tkey = tkey.astype(np.int16)  # a few dozen tiles: sorted by radix
        order = np.argsort(tkey, kind="stable")
        tkey_sorted = tkey[order]
        starts = np.flatnonzero(np.r_[True, tkey_sorted[1:] != tkey_sorted[:-1]])
        ends = np.r_[starts[1:], tkey_sorted.size]
        for a, b in zip(starts.tolist(), ends.tolist(), strict=True):
            sel = order[a:b]
            k = int(tkey_sorted[a])
            key_t = (tx0 + k // nty, ty0 + k % nty)
            t = self.tiles.get(key_t)
            if t is None:
                t = self.tiles[key_t] = Tile(
                    np.zeros((TILE, TILE), np.int32),
                    np.zeros((TILE, TILE)),
                    np.zeros((TILE, TILE)),
                    np.zeros((TILE, TILE)),
                )
            loc = local[sel]
            t.count.reshape(-1)[loc] += c_nz[sel]
            t.sum_z.reshape(-1)[loc] += sums[0][sel]
            t.sum_z2.reshape(-1)[loc] += sums[1][sel]
            t.sum_i.reshape(-1)[loc] += sums[2][sel]
            t.newest_ns = max(t.newest_ns, stamp_ns)
        self.points += int(x.size)
        return int(x.size)

    def evict(self, x: float, y: float, hold: tuple[float, float, int] | None = None) -> int:
        """Drop tiles whose centre is farther than the map length (plus a tile) from (x, y); returns how many.

        ``hold`` = (x, y, stamp_ns) of the oldest detection job still to run: a tile is then kept as well while it
        lies within that reach of its pose or gained points at or after its sweep (a job runs on the road between
        it and the vehicle)."""
        span = TILE * self.cell
        reach = self.length + span
        gone = [k for k in self.tiles if math.hypot((k[0] + 0.5) * span - x, (k[1] + 0.5) * span - y) > reach]
        if hold is not None:
            hx, hy, h_ns = hold
            gone = [
                k
                for k in gone
                if self.tiles[k].newest_ns < h_ns
                and math.hypot((k[0] + 0.5) * span - hx, (k[1] + 0.5) * span - hy) > reach
            ]
        for k in gone:
            del self.tiles[k]
        return len(gone)

    def cell_of(self, x: float, y: float) -> tuple[int, int]:
        return math.floor(x / self.cell), math.floor(y / self.cell)

    def window(self, ix0: int, iy0: int, nx: int, ny: int) -> Window:
        """Cells ix0..ix0+nx-1 by iy0..iy0+ny-1 as dense arrays."""
        cnt = np.zeros((nx, ny), np.int32)
        sz = np.zeros((nx, ny))
        sz2 = np.zeros((nx, ny))
        si = np.zeros((nx, ny))
        newest = 0
        for tx in range(ix0 // TILE, (ix0 + nx - 1) // TILE + 1):
            for ty in range(iy0 // TILE, (iy0 + ny - 1) // TILE + 1):
                t = self.tiles.get((tx, ty))
                if t is None:
                    continue
                a0, a1 = max(tx * TILE, ix0), min((tx + 1) * TILE, ix0 + nx)
                b0, b1 = max(ty * TILE, iy0), min((ty + 1) * TILE, iy0 + ny)
                src = (slice(a0 - tx * TILE, a1 - tx * TILE), slice(b0 - ty * TILE, b1 - ty * TILE))
                dst = (slice(a0 - ix0, a1 - ix0), slice(b0 - iy0, b1 - iy0))
                cnt[dst] = t.count[src]
                sz[dst] = t.sum_z[src]
                sz2[dst] = t.sum_z2[src]
                si[dst] = t.sum_i[src]
                newest = max(newest, t.newest_ns)
        with np.errstate(invalid="ignore", divide="ignore"):
            mean = sz / cnt
            var = np.maximum(sz2 / cnt - mean * mean, 0.0)
            inten = si / cnt
        return Window(cnt, mean, np.sqrt(var), inten, ix0 * self.cell, iy0 * self.cell, self.cell, newest)
