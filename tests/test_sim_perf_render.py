"""The fast paths of the virtual vehicle give the same physics as the plain definitions, and the parallel render
gives the same files as the sequential one (issue 6 follow-up: rendering speed)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from edge.config import load_config
from tools.sim.camera import CameraSim
from tools.sim.distractors import Distractor
from tools.sim.potholes import Pothole
from tools.sim.raycast import _roughness, cast_rays
from tools.sim.render import render
from tools.sim.scenario import Scenario, from_dict
from tools.sim.surface import Groups, Surface, pothole_depression, pothole_visible_depression
from tools.sim.vehicle import Trajectory

ROOT = Path(__file__).resolve().parent.parent
DEFAULT = ROOT / "tools" / "sim" / "scenarios" / "default.toml"


def hump_scene(curvature: float = 0.004) -> Scenario:
    return from_dict(
        {
            "scenario": {"name": "perf", "seed": 7},
            "road": {"length_m": 30.0, "curves": [{"start_m": 5.0, "length_m": 20.0, "curvature_per_m": curvature}]},
            "vehicle": {"speed_mph": 25.0},
            "potholes": [
                {
                    "s_m": 9.0,
                    "t_m": -1.8,
                    "length_m": 0.9,
                    "width_m": 0.7,
                    "depth_m": 0.07,
                    "id": "a",
                    "irregularity": 0.3,
                },
                {
                    "s_m": 10.3,
                    "t_m": -2.2,
                    "length_m": 0.4,
                    "width_m": 0.3,
                    "depth_m": 0.05,
                    "id": "b",
                    "water_fill": 0.6,
                },
            ],
            "distractors": [
                {"kind": "speed_hump", "s_m": 14.0, "t_m": 0.0, "length_m": 3.7, "width_m": 7.2, "height_m": 0.075},
                {"kind": "manhole", "s_m": 8.0, "t_m": -0.8, "length_m": 0.6, "width_m": 0.6, "height_m": -0.01},
                {"kind": "shadow", "s_m": 11.0, "t_m": -1.0, "length_m": 2.0, "width_m": 1.0, "height_m": 0.0},
            ],
        }
    )


def test_fast_pothole_depression_equals_the_definition() -> None:
    surf = Surface(hump_scene())
    rng = np.random.default_rng(1)
    for p in surf.potholes:
        x = p.cx + rng.uniform(-1.2, 1.2, 30000) * p.bound_m
        y = p.cy + rng.uniform(-1.2, 1.2, 30000) * p.bound_m
        x[0], y[0] = p.cx, p.cy  # the centre (theta undefined)
        assert np.abs(pothole_depression(p, x, y) - p.depression(x, y)).max() < 1e-12
        assert np.abs(pothole_visible_depression(p, x, y) - p.visible_depression(x, y)).max() < 1e-12
        assert (pothole_depression(p, x, y) > 0).sum() > 1000


def test_feature_height_with_groups_equals_the_full_evaluation() -> None:
    surf = Surface(hump_scene())
    rng = np.random.default_rng(2)
    x0, y0 = surf.road.point(10.0, -1.0)
    x = float(x0) + rng.uniform(-4, 4, 20000)
    y = float(y0) + rng.uniform(-4, 4, 20000)
    feats: list[Pothole | Distractor] = [*surf.potholes, *surf.distractors]
    groups: Groups = [(f, np.flatnonzero(np.hypot(x - f.cx, y - f.cy) < f.bound_m * 1.5)) for f in feats]
    assert np.array_equal(surf.feature_height(x, y, groups), surf.feature_height(x, y))
    a = surf.appearance(x, y, None, groups)
    b = surf.appearance(x, y)
    for u, v in zip(a, b, strict=True):
        assert np.array_equal(u, v)


def test_route_st_matches_the_tree_lookup_on_a_curve() -> None:
    surf = Surface(hump_scene())
    rng = np.random.default_rng(3)
    s = rng.uniform(0, 30, 5000)
    t = rng.uniform(-6, 6, 5000)
    x, y = surf.road.point(s, t)
    s1, t1 = surf.route_st(x, y, 2.0)
    s2, t2 = surf.road.st(x, y)
    # the same nearest sample but at ties, where adjacent tangent frames differ by curvature * |t| * 0.25 m
    assert np.mean((s1 == s2) & (t1 == t2)) > 0.9
    assert np.abs(s1 - s2).max() < 0.01 * 6 * 0.25 + 1e-6 and np.abs(t1 - t2).max() < 1e-3
    assert np.abs(s1 - s).max() < 0.02 and np.abs(t1 - t).max() < 0.01  # the points' route coordinates


def test_float32_roughness_is_the_road_roughness() -> None:
    surf = Surface(hump_scene())
    rng = np.random.default_rng(4)
    x = 200.0 + rng.uniform(-120, 120, 10000)
    y = -50.0 + rng.uniform(-120, 120, 10000)
    ref = surf.road.roughness(x, y)
    assert np.abs(_roughness(surf.road, x, y) - ref).max() < 2e-6
    assert ref.std() > 5e-4


def test_raised_feature_is_met_before_its_base_and_smooth_steps_agree_with_the_march() -> None:
    sc = hump_scene(curvature=0.0)  # the intact road is the route frame at the ray's origin: exact when straight
    surf = Surface(sc)
    hump = surf.distractors[0]
    # rays from 1.5 m up, 6..2 m before the hump's centre, looking down the road at its crest
    c, s = math.cos(hump.yaw), math.sin(hump.yaw)
    back = np.linspace(6.0, 2.5, 400)
    o = np.stack([hump.cx - back * c, hump.cy - back * s, np.full(back.size, 1.5)], axis=1)
    tgt = np.array([hump.cx, hump.cy, 0.0])
    d = tgt - o
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    stepped = cast_rays(surf, o, d, [hump], roughness=False)
    plane = cast_rays(surf, o, d, [], roughness=False).r
    assert stepped.marched.all()
    hit = o + stepped.r[:, None] * d
    z = surf.height(hit[:, 0], hit[:, 1], roughness=False)
    assert np.abs(hit[:, 2] - z).max() < 0.002  # on the hump's surface
    assert (stepped.r < plane - 0.1).all()  # met well before the road under it
    # the first crossing by brute force: 3000 samples along each ray
    k = np.linspace(0.0, 1.0, 3000)[None, :] * plane[:, None]
    p = o[:, None, :] + k[..., None] * d[:, None, :]
    below = p[..., 2] < surf.height(p[..., 0].ravel(), p[..., 1].ravel(), roughness=False).reshape(k.shape)
    first = k[np.arange(k.shape[0]), below.argmax(axis=1)]
    assert np.abs(stepped.r - first).max() < 0.005


def test_camera_world_points_lie_on_the_surface_on_a_curve_with_a_hump() -> None:
    cfg = load_config(str(ROOT / "edge" / "data" / "sim-vehicle.toml"))
    sc = hump_scene()
    surf = Surface(sc)
    traj = Trajectory(surf, sc.vehicle, sc.seed)
    cam = CameraSim(surf, traj, cfg.camera["front"], sc.seed)
    k = int(5.0 / (25 * 0.44704) * cfg.camera["front"].fps)  # 5 m in: the potholes and the hump ahead
    img = cam.render(k)
    assert img.shape == (720, 1280, 3) and img.dtype == np.uint8
    px, py, pz, _ = cam.world_points(k)
    pose = traj.pose(cam.frame_time(k))
    near = np.hypot(px - pose.x[0], py - pose.y[0]) < 12
    res = pz - surf.height(px, py, roughness=False)
    hump = surf.distractors[0].height(px, py) > 0.01
    assert hump[near].sum() > 20000
    # the road is the route frame linearised at the vehicle (on this 250 m radius curve: crown 0.02 * 0.29 m at
    # 12 m); the hump is ray-cast on a 4-pixel grid and interpolated: within a few mm of its surface
    # (the few pixels on its side walls have no single surface height)
    assert np.percentile(np.abs(res[near & ~hump]), 99.9) < 0.008
    assert np.percentile(np.abs(res[near & hump]), 99) < 0.008
    inside = surf.potholes[0].rho(px, py) < 0.8
    assert inside.sum() > 300 and np.abs(res[inside]).max() < 0.003


def test_parallel_render_writes_the_same_files_as_sequential(tmp_path: Path) -> None:
    cfg = load_config(str(ROOT / "edge" / "data" / "sim-vehicle.toml"))
    sc = hump_scene()
    sensors = ("truth", "gnss", "can", "lidar", "camera")
    a = render(sc, cfg, tmp_path / "a", sensors, camera_frames=8, parallel=True)
    render(sc, cfg, tmp_path / "b", sensors, camera_frames=8, parallel=False)
    assert a["camera_frames"] == 8
    names = sorted(p.name for p in (tmp_path / "a").iterdir())
    assert names == sorted(p.name for p in (tmp_path / "b").iterdir())
    assert {"camera.avi", "camera.stamps.csv", "lidar.pcap", "drive.json"} <= set(names)
    for name in names:
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes(), name


@pytest.mark.parametrize("k", [0, 400])
def test_camera_frames_are_deterministic(k: int) -> None:
    from tools.sim.scenario import load

    cfg = load_config(str(ROOT / "edge" / "data" / "sim-vehicle.toml"))
    sc = load(DEFAULT)
    surf = Surface(sc)
    traj = Trajectory(surf, sc.vehicle, sc.seed)
    a = CameraSim(surf, traj, cfg.camera["front"], sc.seed).render(k)
    b = CameraSim(Surface(sc), traj, cfg.camera["front"], sc.seed).render(k)
    assert np.array_equal(a, b)
