"""Motion depth on rendered frames of a simulated drive (the true speed and yaw rate given)."""

from __future__ import annotations

import numpy as np
from mono_frames import DEPTH_M, drive, frame_at, frame_index, to_vehicle

from edge.config import load_config, shipped_config_path
from services.mono_pipeline.camera_model import CameraModel
from services.mono_pipeline.earlier import choose_earlier
from services.mono_pipeline.observation import Track
from services.mono_pipeline.odometry import Odometry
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
    gap = 3  # 1.3 m at 30 mph and 30 FPS: what choose_earlier takes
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


def frames_at(fps: float, n: int, t_end_s: float = 2.0) -> list[int]:
    return [round((t_end_s - i / fps) * 1e9) for i in range(1, n + 1)]


def steady(speed_mps: float) -> Odometry:
    odo = Odometry()
    for i in range(0, 41):  # 2 s of 20 Hz speed samples
        odo.push(round(i * 0.05e9), speed_mps, 0.0)
    return odo


def test_the_earlier_frame_follows_the_distance_driven_not_a_frame_rate() -> None:
    now = round(2.0e9)
    mph30, mph50 = steady(30 * 0.44704), steady(50 * 0.44704)
    # a 30 FPS camera: 3 frames back at 30 mph (1.34 m), 2 at 50 mph (1.49 m) for the 1.5 m baseline
    assert choose_earlier(now, frames_at(30, 8), mph30, 1.5, 4.8) == frames_at(30, 3)[-1]
    assert choose_earlier(now, frames_at(30, 8), mph50, 1.5, 4.8) == frames_at(30, 2)[-1]
    # a 5 FPS camera: the previous frame, 2.7 m and 4.5 m back (the nearest to 1.5 m by ratio that is held)
    assert choose_earlier(now, frames_at(5, 3), mph30, 1.5, 4.8) == frames_at(5, 1)[0]
    assert choose_earlier(now, frames_at(5, 3), mph50, 1.5, 4.8) == frames_at(5, 1)[0]
    # too far back (70 mph at 5 FPS: 6.3 m), standing still, or no speed known then: no earlier frame
    assert choose_earlier(now, frames_at(5, 3), steady(70 * 0.44704), 1.5, 4.8) is None
    assert choose_earlier(now, frames_at(30, 8), steady(0.0), 1.5, 4.8) is None
    assert choose_earlier(now, frames_at(30, 8), Odometry(), 1.5, 4.8) is None
    assert choose_earlier(now, [now, now + 10**8], mph30, 1.5, 4.8) is None  # only later frames


def test_odometry_integrates_speed_and_yaw_between_samples() -> None:
    odo = Odometry(max_age_s=0.5)
    for i in range(11):  # 1 s, speed rising 10 -> 20 m/s, yaw rate 0.1 rad/s
        odo.push(round(i * 0.1e9), 10.0 + i, 0.1)
    d = odo.distance_at(round(1.0e9))
    assert d is not None and abs(d - 15.0) < 1e-9  # the mean speed over the second
    half = odo.distance_at(round(0.05e9))
    assert half is not None and abs(half - 0.5 * 0.05 * (10.0 + 10.5)) < 1e-9  # inside a step: linear speed
    mo = odo.motion(round(0.2e9), round(0.7e9))
    assert mo is not None and abs(mo.dyaw - 0.05) < 1e-9 and abs(mo.distance - (14.5 * 0.5)) < 0.01
    ahead = odo.distance_at(round(1.4e9))  # after the newest sample: its speed held ...
    assert ahead is not None and abs(ahead - (15.0 + 20.0 * 0.4)) < 1e-9
    assert odo.distance_at(round(1.6e9)) is None  # ... for max_age_s at most
    assert odo.speed_at(round(0.52e9)) == (15.0, 0.1)
    odo.push(round(0.9e9), 99.0, 0.0)  # older than the newest: ignored
    assert odo.speed_at(round(1.0e9)) == (20.0, 0.1)


def test_road_homography_maps_the_road_exactly() -> None:
    from services.mono_pipeline.motion import PlanarMotion, apply_h, road_homography

    cam = CameraModel.from_config(load_config(shipped_config_path()).camera["front"])
    mo = PlanarMotion.from_speed(13.4, 0.05, 0.1)
    h = road_homography(cam, mo, (300, 450, 900, 650))
    uv = np.array([[500.0, 500.0], [700.0, 600.0]])
    g = cam.ground(uv[:, 0], uv[:, 1], 0.0)
    np.testing.assert_allclose(apply_h(h, uv), cam.project(mo.to_earlier(g)), atol=1e-6)
