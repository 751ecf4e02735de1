"""Property tests: invariance to rigid motions of the cloud; convergence as the grid step shrinks."""

from __future__ import annotations

import numpy as np
from geometry_synth import Shape, road_cloud
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from edge.geometry.profile import measure_cloud

BOWL = Shape("paraboloid", 0.25, 0.05)
_BASE, _ = road_cloud([(BOWL, 0.0, 0.0)], n=30_000, size=(1.2, 1.0), seed=11)
_REF = measure_cloud(_BASE, up=np.array([0.0, 0.0, 1.0])).potholes[0]


@settings(max_examples=8, deadline=None)
@given(
    quat=st.lists(st.floats(-1, 1), min_size=4, max_size=4).filter(lambda q: np.linalg.norm(q) > 0.2),
    shift=st.lists(st.floats(-100, 100), min_size=3, max_size=3),
)
def test_rigid_motion_invariance(quat: list[float], shift: list[float]) -> None:
    R = Rotation.from_quat(quat).as_matrix()
    moved = _BASE @ R.T + np.asarray(shift)
    res = measure_cloud(moved, up=R[:, 2])
    assert len(res.potholes) == 1
    p = res.potholes[0]
    step = res.step_m
    assert abs(p.depth_max_m - _REF.depth_max_m) < 1e-3
    assert abs(p.volume_m3 - _REF.volume_m3) < 0.02 * _REF.volume_m3
    assert abs(p.area_m2 - _REF.area_m2) < 2 * np.pi * 0.25 * step
    # the centroid moves with the cloud
    expected = np.zeros(3) @ R.T + np.asarray(shift)
    assert np.linalg.norm(p.centroid_xyz - expected) < 2 * step


@settings(max_examples=6, deadline=None)
@given(radius=st.floats(0.15, 0.3), depth=st.floats(0.02, 0.08))
def test_convergence_as_step_shrinks(radius: float, depth: float) -> None:
    """Cylinder (steep walls: the worst case for a grid): the area error shrinks with the step."""
    shape = Shape("cylinder", radius, depth)
    pts, R = road_cloud([(shape, 0.0, 0.0)], n=120_000, size=(1.0, 1.0), seed=3)
    errors = []
    for m in (25, 50, 100, 200):
        res = measure_cloud(pts, up=R[:, 2], grid_m=m)
        p = res.potholes[0]
        errors.append(abs(p.area_m2 - shape.area) / shape.area)
        assert abs(p.volume_m3 - shape.volume) / shape.volume < 2 * np.pi * radius * res.step_m / shape.area + 0.01
    assert errors[-1] < errors[0]
    assert errors[-1] < 2 * np.pi * radius * (1.0 / 200) / shape.area + 0.005  # within half a cell ring
