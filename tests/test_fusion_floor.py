"""Occlusion-aware floor depth and volume (services/fusion_pipeline/floor.py) on synthetic bowls with a shadow."""

from __future__ import annotations

import numpy as np

from services.fusion_pipeline.detect import DetectConfig, detect
from services.fusion_pipeline.floor import extend_hidden, filled_volume, fit_floor, floor_depth
from services.fusion_pipeline.local_map import Window

STEP = 0.05


def bowl(depth_m: float = 0.08, radius_m: float = 0.4, power: float = 6.0) -> tuple[np.ndarray, np.ndarray]:
    """(mask, depth) of a round bowl d = D (1 - rho^power) on 5 cm cells."""
    n = int(2 * radius_m / STEP) + 4
    c = (np.arange(n) + 0.5) * STEP - n * STEP / 2
    rho = np.hypot(c[:, None], c[None, :]) / radius_m
    mask = rho < 1.0
    return mask, np.where(mask, depth_m * (1.0 - np.minimum(rho, 1.0) ** power), 0.0)


def shadowed(mask: np.ndarray, rows: int) -> np.ndarray:
    """Observed cells: the region less its first ``rows`` rows (behind the near rim), the road around it seen."""
    obs = np.ones(mask.shape, bool)
    r = np.flatnonzero(mask.any(axis=1))
    obs[r[0] : r[0] + rows] &= ~mask[r[0] : r[0] + rows]
    return obs


def test_hidden_cells_are_filled_from_the_profile_not_counted_as_zero() -> None:
    mask, d = bowl()
    obs = shadowed(mask, 7)  # about 40 % of the bowl hidden
    count = np.where(obs, 4, 0)
    true_vol = float(d[mask].sum()) * STEP * STEP
    seen_only = np.where(obs, d, np.nan)
    fit = fit_floor(mask, seen_only, obs, count)
    assert fit is not None
    assert abs(fit.depth_m - 0.08) < 0.012  # the floor fitted from what was seen
    vol = filled_volume(mask, seen_only, obs, fit, STEP)
    zero_vol = filled_volume(mask, seen_only, obs, None, STEP)  # hidden cells as 0 (no fit, nothing given)
    assert abs(vol - true_vol) / true_vol < 0.08
    assert (true_vol - zero_vol) / true_vol > 0.25


def test_a_shallow_gap_fill_is_raised_to_the_profile_but_a_deeper_one_is_kept() -> None:
    mask, d = bowl()
    obs = shadowed(mask, 7)
    count = np.where(obs, 4, 0)
    rim_filled = np.where(obs, d, 0.01)  # hidden cells gap-filled from the near rim: too shallow
    fit = fit_floor(mask, rim_filled, obs, count)
    assert fit is not None
    low = filled_volume(mask, rim_filled, obs, None, STEP)
    assert filled_volume(mask, rim_filled, obs, fit, STEP) > low * 1.2
    deep = np.where(obs, d, 0.2)
    assert filled_volume(mask, deep, obs, fit, STEP) >= filled_volume(mask, deep, obs, None, STEP) - 1e-12


def test_floor_depth_is_raised_by_the_seen_floor_and_never_lowered() -> None:
    mask, d = bowl(depth_m=0.1)
    obs = shadowed(mask, 6)
    rng = np.random.default_rng(3)
    noisy = np.where(obs, d + rng.normal(0, 0.003, d.shape), np.nan)
    fit = fit_floor(mask, noisy, obs, np.where(obs, 3, 0))
    assert fit is not None and np.isfinite(fit.floor_depth_m)
    assert abs(fit.floor_depth_m - 0.1) < 0.01
    assert floor_depth(0.06, fit) == fit.floor_depth_m  # a window straddling the wall read too shallow
    assert floor_depth(0.2, fit) == 0.2
    assert floor_depth(0.05, None) == 0.05


def test_too_few_seen_cells_give_no_fit_and_the_volume_falls_back() -> None:
    mask, d = bowl()
    obs = np.zeros(mask.shape, bool)
    obs[0, 0] = True
    assert fit_floor(mask, np.where(obs, d, np.nan), obs, obs.astype(int)) is None
    assert fit_floor(np.zeros((5, 5), bool), np.zeros((5, 5)), np.ones((5, 5), bool), np.ones((5, 5))) is None
    vol = filled_volume(mask, d, np.ones(mask.shape, bool), None, STEP)
    assert abs(vol - float(d[mask].sum()) * STEP * STEP) < 1e-12


def window_with(recess: np.ndarray, count: int = 6, recess_intensity: float = 25.0) -> Window:
    """A 6 x 6 m map window of flat road (1 mm noise, intensity 25 like asphalt) with ``recess`` (depth, metres)
    pressed in at its centre, returning ``recess_intensity``."""
    n = 120
    rng = np.random.default_rng(5)
    z = rng.normal(0.0, 0.001, (n, n))
    a = (n - recess.shape[0]) // 2
    b = (n - recess.shape[1]) // 2
    z[a : a + recess.shape[0], b : b + recess.shape[1]] -= recess
    cnt = np.full((n, n), count, np.int32)
    inten = np.full((n, n), 25.0)
    inten[a : a + recess.shape[0], b : b + recess.shape[1]] = recess_intensity
    return Window(cnt, z, np.zeros_like(z), inten, 0.0, 0.0, STEP, 0)


def test_detect_rejects_drains_and_shallow_recesses_and_measures_a_bowl() -> None:
    drain = np.full((18, 8), 0.018)  # 0.9 x 0.4 m, 18 mm: a grate's mean depth
    acc, rej = detect(window_with(drain, recess_intensity=60.0), DetectConfig())  # metal: bright
    assert not acc and [r.reason.split(" ")[0] for r in rej] == ["bright"]
    acc, rej = detect(window_with(drain), DetectConfig())  # the same recess in asphalt: its rectangle gives it away
    assert not acc and [r.reason.split(" ")[0] for r in rej] == ["a"]
    acc, rej = detect(window_with(drain, recess_intensity=60.0), DetectConfig(max_brightness=None))
    assert not acc and [r.reason.split(" ")[0] for r in rej] == ["a"]
    _, patch = bowl(depth_m=0.013)
    acc, rej = detect(window_with(patch), DetectConfig())
    assert not acc and rej and all(r.reason.startswith(("shallow", "depth")) for r in rej)
    _, d = bowl(depth_m=0.06)
    acc, _ = detect(window_with(d), DetectConfig())
    assert len(acc) == 1
    assert abs(acc[0].m.depth_max_m - 0.06) < 0.006


def test_the_region_grows_into_its_hidden_part_but_not_into_seen_road() -> None:
    mask, _ = bowl(depth_m=0.1, radius_m=0.5)
    obs = shadowed(mask, 0)
    r = np.flatnonzero(mask.any(axis=1))
    hidden = np.zeros(mask.shape, bool)
    hidden[r[0] : r[0] + 5] = mask[r[0] : r[0] + 5]  # the floor and rim behind the near edge: no point
    obs &= ~hidden
    cut = mask & ~hidden  # the grown region stopped where the gap-fill did
    grown = extend_hidden(cut, obs)
    got = np.count_nonzero(grown & hidden)
    assert got >= 0.8 * np.count_nonzero(hidden)  # most of the hidden part back
    assert not (grown & ~mask & obs).any()  # never a seen road cell
    # where every cell around the region was seen there is nothing to add
    assert np.array_equal(extend_hidden(mask, np.ones(mask.shape, bool)), mask)
    # too few certain boundary cells: unchanged
    tiny = np.zeros((9, 9), bool)
    tiny[4, 4] = True
    assert np.array_equal(extend_hidden(tiny, np.zeros((9, 9), bool)), tiny)


def test_detect_measures_a_bowl_whose_near_part_is_hidden() -> None:
    _, d = bowl(depth_m=0.08, radius_m=0.45)
    win = window_with(d)
    n = win.count.shape[0]
    a = (n - d.shape[0]) // 2
    rows = np.flatnonzero((d > 0).any(axis=1))
    hide = np.zeros(win.count.shape, bool)
    hide[a + rows[0] : a + rows[0] + 6, a : a + d.shape[1]] = True
    hide &= np.pad(d > 0, ((a, n - a - d.shape[0]), (a, n - a - d.shape[1])))
    win.count[hide] = 0
    win.mean[hide] = np.nan
    true_vol = float(d.sum()) * STEP * STEP
    acc, _ = detect(win, DetectConfig())
    plain, _ = detect(win, DetectConfig(fitted_floor=False))
    assert len(acc) == 1 and len(plain) == 1
    assert abs(acc[0].m.volume_m3 - true_vol) < abs(plain[0].m.volume_m3 - true_vol)
    assert abs(acc[0].m.volume_m3 - true_vol) / true_vol < 0.12
    assert abs(acc[0].m.depth_max_m - 0.08) < 0.008
