"""Motion depth on rendered frames of a simulated drive (the true speed and yaw rate given)."""

from __future__ import annotations

import numpy as np
from mono_frames import DEPTH_M, drive, frame_at, frame_index, to_vehicle

from edge.config import load_config, shipped_config_path
from services.mono_pipeline.camera_model import CameraModel
from services.mono_pipeline.depth_motion import frame_gap
from services.mono_pipeline.observation import Track
from services.mono_pipeline.pipeline import MonoPipeline
from tools.sim.vehicle import Trajectory


def true_box(cam: CameraModel, traj: Trajectory, t: float, outline: np.ndarray) -> np.ndarray:
    """The box a perfect detector would give: the true outline projected (stands in for the detector)."""
    xy = np.array([to_vehicle(traj, t, float(x), float(y)) for x, y in outline])
    uv = cam.project(np.column_stack([xy, np.zeros(len(xy))]))
    return np.array([[uv[:, 0].min(), uv[:, 1].min(), uv[:, 0].max(), uv[:, 1].max()]])


def test_pipeline_measures_and_places_the_pothole_in_its_box() -> None:
    cfg = load_config(shipped_config_path())
    cam_cfg = cfg.camera["front"]
    surf, traj, sim = drive(30.0)
    pipe = MonoPipeline(cfg.mono, cam_cfg)
    gap = frame_gap(30 * 0.44704, 30.0, cfg.mono.baseline_m, cfg.mono.max_gap_frames)
    ks = sorted({kk for d in (6.0, 5.2) for kk in (frame_index(30, d) - gap, frame_index(30, d))})
    published = []
    for k in ks:
        t = k / 30.0
        pose = traj.pose(t)
        stamp = 10**18 + round(t * 1e9)
        pipe.push_speed(stamp, float(pose.speed[0]), float(pose.yaw_rate[0]))
        res = pipe.process(frame_at(30, k, sim), stamp, true_box(pipe.cam, traj, t, surf.potholes[0].outline()))
        published += [(tk, st, stamp, t) for tk, st in res.published]
    published += [
        (tk, st, tk.newest_frame_stamp_ns, (tk.newest_frame_stamp_ns - 10**18) / 1e9) for tk, st in pipe.flush()
    ]
    assert published, "no observation"
    p = surf.potholes[0]

    def err(tk: Track) -> float:
        t_seen = (tk.newest_frame_stamp_ns - 10**18) / 1e9
        true_xy = to_vehicle(traj, t_seen, p.cx, p.cy)
        return float(np.hypot(tk.seen_position_m[0] - true_xy[0], tk.seen_position_m[1] - true_xy[1]))

    near = [tk for tk, *_ in published if err(tk) < 0.3]
    assert near, f"nothing within 0.3 m of the pothole: {[(tk.seen_position_m, err(tk)) for tk, *_ in published]}"
    assert len({tk.track_id for tk in near}) == 1, "one pothole, one track"
    tk = near[-1]
    m = tk.best
    assert m.depth_max_m is not None and abs(m.depth_max_m - DEPTH_M) < 0.02
    assert 0.1 < m.area_m2 < 0.4  # true 0.21 m2
    assert m.severity_fhwa in ("moderate", "high")  # the true 50 mm sits on the FHWA boundary
    assert m.edges.shape[0] > 0 and m.evidence_jpeg is not None and m.evidence_jpeg[:2] == b"\xff\xd8"


def test_frame_gap_follows_speed() -> None:
    assert frame_gap(30 * 0.44704, 30, 1.5, 6) == 3
    assert frame_gap(50 * 0.44704, 30, 1.5, 6) == 2
    assert frame_gap(2.0, 30, 1.5, 6) == 6
    assert frame_gap(0.0, 30, 1.5, 6) == 6


def test_road_homography_maps_the_road_exactly() -> None:
    from services.mono_pipeline.motion import PlanarMotion, apply_h, road_homography

    cam = CameraModel.from_config(load_config(shipped_config_path()).camera["front"])
    mo = PlanarMotion.from_speed(13.4, 0.05, 0.1)
    h = road_homography(cam, mo, (300, 450, 900, 650))
    uv = np.array([[500.0, 500.0], [700.0, 600.0]])
    g = cam.ground(uv[:, 0], uv[:, 1], 0.0)
    np.testing.assert_allclose(apply_h(h, uv), cam.project(mo.to_earlier(g)), atol=1e-6)
