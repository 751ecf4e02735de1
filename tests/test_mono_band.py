"""Closed-form triangulation, the bird's-eye evidence grid, the paint mask, the road background and the track
rules, on exact synthetic geometry; then the camera-only pipeline (no detector) on rendered frames."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from mono_frames import DEPTH_M, drive, frame_at, frame_index, to_vehicle

from edge.config import load_config, shipped_config_path
from edge.config.schema import MonoConfig
from services.mono_pipeline.analyse import Measurement
from services.mono_pipeline.band import BandSearch, BandSettings, background
from services.mono_pipeline.camera_model import CameraModel
from services.mono_pipeline.motion import PlanarMotion
from services.mono_pipeline.observation import TrackSet
from services.mono_pipeline.pipeline import MonoPipeline
from services.mono_pipeline.triangulate import heights, plane_parallax


def camera() -> CameraModel:
    return CameraModel.from_config(load_config(shipped_config_path()).camera["front"])


@pytest.mark.parametrize("yaw_rate", [0.0, 0.3])
def test_closed_form_heights_are_exact(yaw_rate: float) -> None:
    """Points at known heights on the rays of a crop's cells, seen from the earlier camera: the flow they would
    show against the road-plane warp gives back exactly their heights (not a linearisation)."""
    cam = camera()
    mo = PlanarMotion.from_speed(13.4, yaw_rate, 0.1)
    x0, y0, sx = 400.0, 450.0, 2.0  # a crop of 100 x 60 cells, two pixels a cell
    c2f = np.array([[sx, 0, x0], [0, sx, y0], [0, 0, 1]])
    pp = plane_parallax(cam, mo).on_cells(c2f)
    ii, jj = np.mgrid[0:60, 0:100].astype(np.float64)
    h_true = 0.08 * np.sin(jj / 15.0) * np.cos(ii / 9.0)  # +-80 mm
    u, v = x0 + sx * jj.ravel(), y0 + sx * ii.ravel()
    p = cam.ground(u, v, h_true.ravel())
    m = cam.project(mo.to_earlier(p))  # the earlier pixel of each point
    # the flow: the cell whose road-plane warp lands on m
    hinv = np.linalg.inv(pp.hm)
    q = np.column_stack([m, np.ones(len(m))]) @ hinv.T
    cells = q[:, :2] / q[:, 2:]
    flow = (cells - np.column_stack([jj.ravel(), ii.ravel()])).reshape(60, 100, 2).astype(np.float32)
    hs = heights(pp, flow, (720, 1280), with_sensitivity=True)
    assert hs.valid.all()
    np.testing.assert_allclose(hs.height, h_true, atol=2e-4)  # float32 arithmetic
    # sensitivity: pixels of parallax per metre of height, a few tens of pixels at 5-6 m, 13.4 m/s x 0.1 s
    assert 5.0 < float(np.median(hs.sensitivity)) < 200.0


def settings(**kw: float) -> BandSettings:
    base = dict(near_m=5.0, far_m=12.0, half_width_m=2.7, scale=0.5, min_depth_m=0.015, min_size_m=0.15, max_rois=3)
    base.update(kw)
    return BandSettings(**base)  # type: ignore[arg-type]


def test_grid_evidence_moves_with_the_vehicle() -> None:
    band = BandSearch(camera(), settings())
    r, q = 40, 54  # x = 12 - 40.5 * 0.05 = 9.975 m, y = 2.7 - 54.5 * 0.05 = -0.025 m
    band.sum_w[r, q] = 1.0
    band.sum_wd[r, q] = 0.05
    band.carry(PlanarMotion(1.0, 0.0, 0.0))  # 1 m ahead: the point is now 1 m nearer, 20 rows down
    rr, qq = np.unravel_index(int(np.argmax(band.sum_w)), band.sum_w.shape)
    assert (rr, qq) == (r + 20, q)
    assert band.sum_wd[rr, qq] / band.sum_w[rr, qq] == pytest.approx(0.05, rel=1e-4)
    band.carry(PlanarMotion(0.0, 0.5, 0.0))  # 0.5 m to the left: the point is 10 columns further right
    rr2, qq2 = np.unravel_index(int(np.argmax(band.sum_w)), band.sum_w.shape)
    assert (rr2, qq2) == (r + 20, q + 10)


def test_paint_mask_marks_a_stripe_not_the_asphalt() -> None:
    cam = camera()
    band = BandSearch(cam, settings())
    rng = np.random.default_rng(0)
    img = np.clip(rng.normal(100, 12, (720, 1280)), 0, 255).astype(np.uint8)
    img = np.asarray(cv2.GaussianBlur(img, (3, 3), 0.8), dtype=np.uint8)
    cv2.line(img, (700, 600), (660, 330), 230, 8)  # a lane line
    m = band.paint_mask(img)
    x0, y0 = band.band[0], band.band[1]
    on_line = m[int((450 - y0) * 0.5), int((680 - x0) * 0.5) - 2 : int((680 - x0) * 0.5) + 3]
    assert on_line.any()
    # away from the line (more than 24 px): the texture is not paint
    rows, cols = np.mgrid[0 : m.shape[0], 0 : m.shape[1]]
    u, v = x0 + (cols + 0.5) / 0.5 - 0.5, y0 + (rows + 0.5) / 0.5 - 0.5
    line_u = 700 - 40 * (600 - v) / 270
    assert m[np.abs(u - line_u) > 24].mean() < 0.002


def test_background_follows_the_crown_and_keeps_the_pothole() -> None:
    rows, cols = 139, 640
    ii, jj = np.mgrid[0:rows, 0:cols].astype(np.float32)
    crown = np.where(jj < 200, -0.0003 * (200 - jj), 0.0)  # the other lane falls away: 60 mm at the edge
    h = (crown + 0.002 * ii / rows).astype(np.float32)
    pot = np.hypot((jj - 420) / 40, (ii - 90) / 15) < 1
    h[pot] -= 0.05
    bg = background(h, np.ones(h.shape, bool))
    depth = bg - h
    assert float(np.median(depth[pot])) == pytest.approx(0.05, abs=0.008)
    road = ~pot & (jj >= 40)  # the outermost blocks only extrapolate
    assert float(np.percentile(np.abs(depth[road]), 95)) < 0.012


def meas(x: float, y: float, stamp: int, length: float = 0.4) -> Measurement:
    half = length / 2
    sq = np.array([[-half, -0.2], [half, -0.2], [half, 0.2], [-half, 0.2]]) + np.array([x, y])
    return Measurement(
        stamp,
        None,
        (0, 0, 10, 10),
        "metric",
        (x, y),
        sq.astype(np.float32),
        0.16,
        length,
        0.4,
        0.5,
        "moderate",
        0.1,
        np.zeros((0, 2), np.float32),
        np.zeros((0, 2), np.int32),
        depth_max_m=0.05,
    )


def test_a_spike_seen_once_is_never_published_a_pothole_seen_twice_is() -> None:
    ts = TrackSet(0.6, 2, 8, 4.4)
    out = []
    for i in range(6):
        found = [meas(8.0 - 0.5 * i, -0.5, i)]
        if i == 1:
            found.append(meas(9.0, 1.5, i))  # a flow spike, once
        out += ts.update(found, i)
        ts.predict(PlanarMotion(0.0, 0.0, 0.0))
    out += ts.flush()
    ids = {t.track_id for t, _ in out}
    assert len(ids) == 1, "the spike was published"
    assert [s for _, s in out].count("final") == 1


def test_a_large_pothole_whose_centroid_shifts_stays_one_track_a_cluster_stays_two() -> None:
    ts = TrackSet(0.6, 2, 8, 4.4)
    ts.update([meas(9.0, 0.0, 0, length=1.4)], 0)  # far: only the far wall seen
    ts.update([meas(8.35, 0.0, 1, length=1.4)], 1)  # 0.65 m nearer: beyond gate_m, inside its outline
    assert len(ts.tracks) == 1 and ts.tracks[0].hits == 2
    ts = TrackSet(0.6, 2, 8, 4.4)
    for i in range(3):  # two potholes of a cluster, 0.8 m apart centre to centre
        ts.update([meas(9.0 - 0.3 * i, 0.0, i), meas(8.2 - 0.3 * i, 0.0, i)], i)
        ts.predict(PlanarMotion(0.3, 0.0, 0.0))
    assert len(ts.tracks) == 2 and all(t.hits == 3 for t in ts.tracks)


def test_camera_only_pipeline_finds_measures_and_tracks_the_pothole() -> None:
    """No detector: the band search finds the pothole between 12 and 5 m, the tracks measure it every frame,
    one final observation comes out near the truth with its depth (every second frame processed: 15 FPS)."""
    cfg = load_config(shipped_config_path())
    surf, traj, sim = drive(30.0)
    pipe = MonoPipeline(cfg.mono, cfg.camera["front"])
    k0, k1 = frame_index(30, 12.5), frame_index(30, 3.8)
    finals = []
    first_seen_x = None
    p = surf.potholes[0]
    for k in range(k0, k1 + 1):
        t = k / 30.0
        pose = traj.pose(t)
        stamp = 10**18 + round(t * 1e9)
        pipe.push_speed(stamp, float(pose.speed[0]), float(pose.yaw_rate[0]))
        img = frame_at(30, k, sim)
        if (k - k0) % 2:
            pipe.remember(img, stamp)
            continue
        res = pipe.process(img, stamp)
        assert res.roi_source in ("", "motion-candidates")
        if first_seen_x is None and pipe.tracks.tracks:
            first_seen_x = to_vehicle(traj, t, p.cx, p.cy)[0]
        finals += [tk for tk, st in res.published if st == "final"]
    finals += [tk for tk, _ in pipe.flush()]
    assert len(finals) == 1, [(f.seen_position_m, f.hits) for f in finals]
    tk = finals[0]
    t_seen = (tk.newest_frame_stamp_ns - 10**18) / 1e9
    tx, ty = to_vehicle(traj, t_seen, p.cx, p.cy)
    assert math.hypot(tk.seen_position_m[0] - tx, tk.seen_position_m[1] - ty) < 0.3
    assert tk.best.depth_max_m is not None and abs(tk.best.depth_max_m - DEPTH_M) < 0.015
    assert first_seen_x is not None and first_seen_x > 6.5, f"found only at {first_seen_x} m"
    assert tk.hits >= 4


def test_band_defaults_cover_five_to_twelve_metres() -> None:
    c = MonoConfig()
    assert c.candidate_near_m <= 5.0 and c.candidate_far_m >= 12.0
