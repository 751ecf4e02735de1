"""region.open_region: spurs thinner than three cells go, the body stays; and its effect through measure_grid."""

from __future__ import annotations

import numpy as np

from edge.geometry.plane import Plane
from edge.geometry.profile import ProfileConfig, measure_grid
from edge.geometry.region import open_region


def _disc(n: int, r: float, c: tuple[float, float]) -> np.ndarray:
    i, j = np.mgrid[0:n, 0:n]
    return (i - c[0]) ** 2 + (j - c[1]) ** 2 <= r * r


def test_a_one_cell_tail_is_cut_and_the_disc_kept() -> None:
    disc = _disc(40, 6.0, (20, 20))
    tail = np.zeros_like(disc)
    tail[20, 26:38] = True  # a one-cell-wide leak 12 cells long
    got = open_region(disc | tail, (20, 20))
    assert not got[20, 28:38].any()
    kept = np.count_nonzero(got & disc) / np.count_nonzero(disc)
    assert kept > 0.9 and np.count_nonzero(got & ~disc) == 0


def test_the_seed_picks_its_part_and_a_thin_region_vanishes() -> None:
    a = _disc(40, 4.0, (10, 10))
    b = _disc(40, 7.0, (28, 28))
    bridge = np.zeros_like(a)
    bridge[np.arange(13, 22), np.arange(13, 22)] = True  # a diagonal one-cell bridge between them
    m = a | b | bridge
    assert np.array_equal(open_region(m, (10, 10)) & b, np.zeros_like(b))
    assert np.count_nonzero(open_region(m) & b) > 0.9 * np.count_nonzero(b)  # no seed: the largest part
    line = np.zeros((20, 20), bool)
    line[5, 2:18] = True
    assert not open_region(line).any()


def test_measure_grid_area_with_and_without_opening() -> None:
    n, step = 60, 0.05
    depth = np.where(_disc(n, 8.0, (30, 30)), 0.05, 0.0)
    depth[30, 38:55] = 0.02  # a shallow one-cell groove leaving the hole (a crack)
    height = -depth
    obs = np.ones((n, n), bool)
    flat = Plane(normal=np.array([0.0, 0.0, 1.0]), offset=0.0)
    base = ProfileConfig(seed_depth_m=0.01, depth_threshold_m=0.005)
    plain = measure_grid(height, obs, step_m=step, plane=flat, config=base).potholes[0]
    opened = measure_grid(
        height,
        obs,
        step_m=step,
        plane=flat,
        config=ProfileConfig(seed_depth_m=0.01, depth_threshold_m=0.005, open_regions=True),
    ).potholes[0]
    disc_area = np.count_nonzero(_disc(n, 8.0, (30, 30))) * step * step
    assert plain.length_m > 1.1  # the groove drags the outline 0.85 m out
    assert abs(opened.area_m2 - disc_area) / disc_area < 0.1 and opened.length_m < 0.9
