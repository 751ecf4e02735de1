"""Mono at whatever frame rate it gets (the pure pipeline): a 30 FPS camera processed at 5 FPS (the frames between
only held as earlier frames, as a slow service does) still publishes the drive's pothole, whichever frames
the 5 FPS happen to fall on; without the second look it mostly would not."""

from __future__ import annotations

import math

import pytest
from mono_frames import DEPTH_M, drive, frame_at, frame_index, to_vehicle

from edge.config import load_config, shipped_config_path
from services.mono_pipeline.observation import Track
from services.mono_pipeline.pipeline import MonoPipeline

STRIDE = 6  # 5 FPS of the 30 FPS camera


def run(mph: float, phase: int, *, second_look: bool = True) -> list[Track]:
    """The drive from 13 m before the pothole until it is 2 m ahead (out of the view), the true speed, every
    STRIDE-th frame from ``phase`` processed (the others remembered): the final tracks."""
    cfg = load_config(shipped_config_path())
    _, traj, sim = drive(mph)
    pipe = MonoPipeline(cfg.mono, cfg.camera["front"])
    if not second_look:
        pipe.second_look = lambda stamp_ns: None  # type: ignore[method-assign]
    finals: list[Track] = []
    for k in range(frame_index(mph, 13.0), frame_index(mph, 2.0) + 1):
        t = k / 30.0
        pose = traj.pose(t)
        stamp = 10**18 + round(t * 1e9)
        pipe.push_speed(stamp, float(pose.speed[0]), float(pose.yaw_rate[0]))
        if (k - phase) % STRIDE:
            pipe.remember(frame_at(mph, k, sim), stamp)
            continue
        finals += [tk for tk, st in pipe.process(frame_at(mph, k, sim), stamp).published if st == "final"]
    return finals + [tk for tk, _ in pipe.flush()]


def found_the_pothole(finals: list[Track], mph: float) -> bool:
    """Exactly one final, within 0.4 m of the true pothole where it was then, its depth within 20 mm."""
    surf, traj, _ = drive(mph)
    p = surf.potholes[0]
    if len(finals) != 1:
        return False
    tk = finals[0]
    tx, ty = to_vehicle(traj, (tk.newest_frame_stamp_ns - 10**18) / 1e9, p.cx, p.cy)
    near = math.hypot(tk.seen_position_m[0] - tx, tk.seen_position_m[1] - ty) < 0.4
    deep = tk.best.depth_max_m is not None and abs(tk.best.depth_max_m - DEPTH_M) < 0.02
    return near and deep and tk.hits >= 2


@pytest.mark.parametrize(("mph", "at_least"), [(30.0, 6), (50.0, 5)])
def test_a_30_fps_camera_processed_at_5_fps_still_publishes_the_pothole(mph: float, at_least: int) -> None:
    """Of the six ways 5 FPS can fall on the drive's frames, at 30 mph every one finds the pothole; at 50 mph
    (4.5 m between frames processed) one may see it only too far (8.7 m) and then below the image."""
    found = [found_the_pothole(run(mph, phase), mph) for phase in range(STRIDE)]
    assert sum(found) >= at_least, found


def test_without_the_second_look_5_fps_loses_most_potholes() -> None:
    """What the second look is for: the same drives at 30 mph with it switched off confirm the pothole in at
    most half of the phases (it is measured once before it leaves the view)."""
    found = [found_the_pothole(run(30.0, phase, second_look=False), 30.0) for phase in range(STRIDE)]
    assert sum(found) <= 3, found


def test_a_bad_rate_or_baseline_is_a_config_error_that_names_the_key() -> None:
    import tomllib

    from edge.config import ConfigError, from_dict

    tree = tomllib.loads(shipped_config_path().read_text())
    tree.setdefault("mono", {}).update({"max_fps": -1.0, "baseline_m": 2.0, "max_baseline_m": 1.5})
    with pytest.raises(ConfigError) as err:
        from_dict(tree, "test.toml")
    found = [str(p) for p in err.value.problems]
    assert any(p.startswith("mono.max_fps") and "must be >= 0" in p for p in found), found
    assert any(p.startswith("mono.max_baseline_m") and "must exceed mono.baseline_m" in p for p in found), found
