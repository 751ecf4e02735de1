"""Wireframe and severity on synthetic depth maps: a bowl, a step, a flat patch, noise."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from edge.config.schema import MonoConfig
from services.mono_pipeline import wireframe
from services.mono_pipeline.severity_score import contour_irregularity, region_mask, severity

N = 96


def bowl(depth: float = 0.05, radius: float = 30.0, irregular: float = 0.0, n: int = N) -> np.ndarray:
    yy, xx = np.mgrid[0:n, 0:n].astype(float) - n / 2
    th = np.arctan2(yy, xx)
    r = radius * (1 + irregular * np.cos(5 * th))
    rho = np.hypot(xx, yy) / r
    return np.where(rho < 1, depth * (1 - np.minimum(rho, 1) ** 6), 0.0).astype(np.float32)


def edges_obey(wf: wireframe.Wireframe, delta: float, alpha_deg: float) -> None:
    assert wf.edges.shape[0] > 0
    assert np.all(wf.edge_lengths() < delta)
    assert np.all(wf.edge_angle_diffs() < math.radians(alpha_deg))
    assert np.all(wf.edges[:, 0] < wf.edges[:, 1])


@pytest.mark.parametrize(("delta", "alpha"), [(3.0, 30.0), (2.0, 10.0), (4.5, 60.0)])
def test_bowl_boundary_is_the_rim_and_every_edge_obeys_delta_and_alpha(delta: float, alpha: float) -> None:
    d = bowl()
    z, _b, wf = wireframe.build(d, None, 1.0, delta, alpha)
    assert z.min() == pytest.approx(0.0) and z.max() == pytest.approx(1.0, abs=1e-4)
    r = np.hypot(wf.nodes[:, 0] - N / 2, wf.nodes[:, 1] - N / 2)
    assert wf.nodes.shape[0] > 50
    assert np.all((r > 20) & (r < 33)), "boundary nodes lie on the steep wall near the rim"
    edges_obey(wf, delta, alpha)
    # exhaustive check against a brute-force graph on the same nodes
    dist = np.hypot(*(wf.nodes[:, None, :] - wf.nodes[None, :, :]).transpose(2, 0, 1))
    dth = np.abs(wf.orientation[:, None] - wf.orientation[None, :])
    dth = np.minimum(dth, np.pi - dth)
    brute = np.triu((dist < delta) & (dth < math.radians(alpha)), 1)
    assert brute.sum() == wf.edges.shape[0]


def test_step_boundary_is_the_step_line() -> None:
    d = np.zeros((40, 60), np.float32)
    d[:, 30:] = 0.03
    _, _b, wf = wireframe.build(d, None, 1.0, 3.0, 30.0)
    assert set(np.unique(wf.nodes[:, 0]).astype(int)) <= {29, 30}
    edges_obey(wf, 3.0, 30.0)


def test_flat_patch_has_no_boundary_and_noise_only_scattered_nodes() -> None:
    flat = np.full((50, 50), 0.02, np.float32)
    _, _b, wf = wireframe.build(flat, None, 1.0, 3.0, 30.0)
    assert wf.nodes.shape[0] == 0 and wf.edges.shape[0] == 0
    rng = np.random.default_rng(0)
    noise = rng.normal(0, 0.002, (50, 50)).astype(np.float32)
    _, bn, wfn = wireframe.build(noise, None, 1.0, 3.0, 30.0)
    assert 0.05 < bn.mean() < 0.3  # mu + 1 sigma of a noise gradient
    if wfn.edges.size:
        assert np.all(wfn.edge_lengths() < 3.0)


def test_noisy_bowl_still_finds_the_rim() -> None:
    rng = np.random.default_rng(1)
    d = bowl() + rng.normal(0, 0.001, (N, N)).astype(np.float32)
    _, _b, wf = wireframe.build(d, None, 1.0, 3.0, 30.0)
    r = np.hypot(wf.nodes[:, 0] - N / 2, wf.nodes[:, 1] - N / 2)
    assert np.mean((r > 20) & (r < 33)) > 0.8


def score_of(d: np.ndarray, area_m2: float, cfg: MonoConfig | None = None) -> float:
    c = cfg or MonoConfig()
    z = wireframe.normalise(d)
    region = region_mask(z, np.ones(d.shape, bool), c.region_level)
    return severity(d, z, region, c, metric=True, area_m2=area_m2).score


def test_score_rises_with_depth_area_and_irregularity() -> None:
    s_depth = [score_of(bowl(depth=dep), 0.2) for dep in (0.01, 0.03, 0.06, 0.09)]
    assert all(a < b for a, b in itertools.pairwise(s_depth))
    s_area = [score_of(bowl(depth=0.04, radius=r), a) for r, a in ((10, 0.05), (20, 0.2), (30, 0.45))]
    assert all(a < b for a, b in itertools.pairwise(s_area))
    irr = [contour_irregularity(bowl(radius=25, irregular=k) > 0.01) for k in (0.0, 0.15, 0.3)]
    assert all(a < b for a, b in itertools.pairwise(irr))
    assert irr[0] < 0.2  # a digitised disc (chain-code perimeter)
    s_irr = [score_of(bowl(depth=0.04, radius=25, irregular=k), 0.2) for k in (0.0, 0.3)]
    assert s_irr[0] < s_irr[1]


def test_classes_follow_eta_thresholds() -> None:
    cfg = MonoConfig(eta1=0.2, eta2=0.5)
    z = wireframe.normalise(bowl(depth=0.01))
    shallow = severity(bowl(depth=0.01), z, z > 0.35, cfg, metric=True, area_m2=0.02)
    deep = severity(bowl(depth=0.12), z, z > 0.35, cfg, metric=True, area_m2=0.6)
    assert shallow.klass == "minor" and deep.klass == "severe"
    assert 0.0 <= shallow.score < deep.score <= 1.0
