"""The camera side of the fusion pipeline on a simulated drive (in process): evidence crops, detector boxes that
confirm a geometric candidate, camera-only candidates, and a camera that stops mid-drive.

The drive is tests/test_fusion_pipeline.py's (3 potholes, 60 m at 30 mph); frames come from the simulator's
camera renderer (every 3rd frame: 10 Hz, like a detector that keeps up with every 3rd frame) in step with the
sweeps. Detector boxes are built from the ground truth: each true pothole's rim projected into the frame with
the renderer's own camera model (tools/fusion_sim_camera.py), independent of the pipeline's projector.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import cv2
import numpy as np
import pytest

from edge.config import load_config, shipped_config_path
from edge.messages import Array, CameraFrame, DetectionBoxes, Observation
from services.fusion_pipeline.boxes import BOX_REPORT_DEPTH_M
from services.fusion_pipeline.evidence import MIN_AREA_PX, Projector
from services.fusion_pipeline.pipeline import FusionPipeline
from tools.fusion_sim import SimDrive, SimStep
from tools.fusion_sim_camera import CameraFeed, pothole_outline, vehicle_of_world
from tools.sim.distractors import Distractor
from tools.sim.potholes import Pothole
from tools.sim.scenario import random_scenario

Box = tuple[float, float, float, float]
MARGIN_PX = 24  # best_crop's margin around the outline


@dataclass
class Drive:
    d: SimDrive
    steps: list[SimStep]
    feed: CameraFeed
    outlines: list[np.ndarray]  # world rims of the true potholes

    def pothole_of(self, o: Observation, gate_m: float = 0.6) -> int | None:
        """The index of the true pothole an observation lies on (world distance to its centre)."""
        e, n = self.world(o)
        best = min(range(len(self.d.surface.potholes)), key=lambda j: self._dist(j, e, n))
        return best if self._dist(best, e, n) < gate_m else None

    def _dist(self, j: int, e: float, n: float) -> float:
        p = self.d.surface.potholes[j]
        return math.hypot(p.cx - e, p.cy - n)

    def world(self, o: Observation) -> tuple[float, float]:
        return self.d.world_of_vehicle((o.stamp_ns - self.d.start_ns) / 1e9, o.position_m[0], o.position_m[1])


@dataclass
class Run:
    pipe: FusionPipeline
    fed: list[int]  # frame stamps handed to the pipeline
    scan_obs: list[Observation] = field(default_factory=list)
    box_obs: list[tuple[Observation, int]] = field(default_factory=list)  # (observation, the box's frame stamp)
    log: list[tuple[str, int, int]] = field(default_factory=list)  # ("box", pothole, stamp) / ("obs", track, stamp)


@pytest.fixture(scope="module")
def drive() -> Drive:
    cfg = load_config(shipped_config_path())
    assert cfg.fusion.camera in cfg.camera  # the shipped config fuses its front camera
    d = SimDrive(random_scenario(3, 7, 30.0, length_m=60.0), cfg)
    outlines = [pothole_outline(d.surface, p) for p in d.surface.potholes]
    return Drive(d, list(d.steps()), CameraFeed(d, every=3), outlines)


def _boxes_msg(f: CameraFrame, boxes: list[Box]) -> DetectionBoxes:
    a = np.asarray(boxes, np.float32).reshape(-1, 4)
    return DetectionBoxes(
        stamp_ns=f.stamp_ns,
        recv_mono_ns=0,
        seq=f.seq,
        source="test-detector",
        clock=f.clock,
        frame_seq=f.seq,
        width=f.width,
        height=f.height,
        boxes=Array.from_numpy(a),
        scores=Array.from_numpy(np.full(len(a), 0.9, np.float32)),
        classes=Array.from_numpy(np.zeros(len(a), np.int32)),
    )


def _run(
    dr: Drive,
    *,
    frames: bool = True,
    stop_s: float | None = None,
    boxes: Callable[[float], list[tuple[int, Box]]] | None = None,
) -> Run:
    """The drive through a pipeline: per sweep speeds, fixes, then its frames (each with its boxes: (pothole index
    or -1, box) at the frame's drive time), then the scan, like the service's loop."""
    pipe = FusionPipeline.from_config(dr.d.cfg)
    assert pipe.camera is not None
    run = Run(pipe, [])
    for st, fr in dr.feed.interleave(dr.steps, stop_s):
        for s in st.speeds:
            pipe.on_speed(s)
        for g in st.fixes:
            pipe.on_fix(g)
        for f in fr if frames else []:
            run.fed.append(f.stamp_ns)
            pipe.on_frame(f)
            bx = boxes(dr.feed.drive_time(f.stamp_ns)) if boxes else []
            if bx:
                run.log.extend(("box", j, f.stamp_ns) for j, _ in bx)
                run.box_obs.extend((o, f.stamp_ns) for o in pipe.on_boxes(_boxes_msg(f, [b for _, b in bx])))
        for o in pipe.on_scan(st.scan):
            run.scan_obs.append(o)
            run.log.append(("obs", o.track_id, o.stamp_ns))
    return run


def _lidar_view(obs: list[Observation]) -> list[tuple[object, ...]]:
    """What the LiDAR decides of each observation (the camera must not change it)."""
    return [(o.track_id, o.status, o.stamp_ns, o.position_m, o.depth_max_m, o.area_m2, o.coverage) for o in obs]


@pytest.fixture(scope="module")
def lidar_run(drive: Drive) -> Run:
    return _run(drive, frames=False)


@pytest.fixture(scope="module")
def camera_run(drive: Drive) -> Run:
    return _run(drive)


def _decode(jpeg: bytes) -> np.ndarray:
    img = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
    assert img is not None, "evidence is not a JPEG OpenCV reads"
    return np.asarray(img)


def _truth_area_px(dr: Drive, j: int, stamp_ns: int) -> float:
    uv, front = dr.feed.project_world(dr.feed.drive_time(stamp_ns), dr.outlines[j])
    assert front.all()
    return abs(float(cv2.contourArea(uv.astype(np.float32))))


def test_the_pipelines_projector_agrees_with_the_renderer(drive: Drive) -> None:
    """edge/transforms.py's vehicle -> optical transform and K (what the pipeline projects with) against the camera
    model the frames are rendered with; the pipeline's flat vehicle frame ignores the body's pitch and heave."""
    cam = drive.d.cfg.camera[drive.d.cfg.fusion.camera]
    proj = Projector(cam)
    n = 0
    for t in (0.3, 0.6, 0.9, 1.5, 1.8, 2.4):
        for ol in drive.outlines:
            uv_r, front_r = drive.feed.project_world(t, ol)
            vx, vy = zip(*(vehicle_of_world(drive.d, t, float(e), float(nn)) for e, nn in ol[:, :2]), strict=True)
            uv_p, front_p = proj.project(np.column_stack([vx, vy, np.zeros(len(vx))]))
            assert (front_r == front_p).all()
            if not front_r.all():
                continue  # passed
            err = np.abs(uv_p - uv_r).max()
            assert err < 4.0, (t, err)  # the body pitches a fraction of a degree on its suspension
            n += int(np.ptp(uv_r[:, 1]) > 20.0)  # near enough to be tens of pixels tall
    assert n >= 3


def test_final_observations_carry_evidence_of_a_fed_frame(drive: Drive, lidar_run: Run, camera_run: Run) -> None:
    buffer_ns = drive.d.cfg.fusion.frame_buffer_s * 1e9
    # no frames: no evidence anywhere, and the LiDAR decides the same with or without the camera
    assert lidar_run.scan_obs and all(
        o.evidence_jpeg is None and o.newest_frame_stamp_ns is None for o in lidar_run.scan_obs
    )
    assert _lidar_view(camera_run.scan_obs) == _lidar_view(lidar_run.scan_obs)
    finals = [o for o in camera_run.scan_obs if o.status == "final"]
    assert sorted(j for o in finals if (j := drive.pothole_of(o)) is not None) == [0, 1, 2] and len(finals) == 3
    # evidence is chosen when a candidate is final: provisional observations carry none
    assert all(o.evidence_jpeg is None for o in camera_run.scan_obs if o.status == "provisional")
    for o in finals:
        j = drive.pothole_of(o)
        assert j is not None and o.evidence_jpeg is not None and o.newest_frame_stamp_ns is not None
        assert 2_000 < len(o.evidence_jpeg) < 300_000
        img = _decode(o.evidence_jpeg)
        h, w = img.shape[:2]
        assert 2 * MARGIN_PX < w <= 1280 and 2 * MARGIN_PX < h <= 720
        fs = o.newest_frame_stamp_ns
        assert fs in camera_run.fed and 0 <= o.stamp_ns - fs <= buffer_ns
        # the crop is where that pothole is in that frame: find it in the frame, compare with the truth's box
        frame = drive.feed.frame(drive.feed.index_of(fs)).image.to_numpy()
        assert drive.feed.stamp_ns(drive.feed.index_of(fs)) == fs
        box = drive.feed.box_of(drive.feed.drive_time(fs), drive.outlines[j])
        assert box is not None, "the evidence frame does not hold the whole pothole"
        score = cv2.matchTemplate(frame, img, cv2.TM_CCOEFF_NORMED)
        _, best, _, (mx, my) = cv2.minMaxLoc(score)
        assert best > 0.6
        # the crop holds the whole pothole (the detected outline, margin around it, contains the true rim) and
        # not much more (the true rim's box with the margin: the detected outline may stray a few decimetres)
        assert mx <= box[0] + 4 and my <= box[1] + 4 and mx + w >= box[2] - 4 and my + h >= box[3] - 4
        ex0, ey0 = max(int(box[0]) - MARGIN_PX, 0), max(int(box[1]) - MARGIN_PX, 0)
        ex1, ey1 = min(int(box[2]) + MARGIN_PX, 1280), min(int(box[3]) + MARGIN_PX, 720)
        assert w * h <= 2.0 * (ex1 - ex0) * (ey1 - ey0), (w, h, ex1 - ex0, ey1 - ey0)
        # the outline is drawn (red), and the pothole is large enough in it to be seen
        red = (img[:, :, 2] > 170) & (img[:, :, 1] < 90) & (img[:, :, 0] < 90)
        assert np.count_nonzero(red) > w  # a closed line around the pothole, 2 px wide
        assert _truth_area_px(drive, j, fs) >= MIN_AREA_PX


def _truth_boxes(dr: Drive) -> Callable[[float], list[tuple[int, Box]]]:
    def boxes(t: float) -> list[tuple[int, Box]]:
        out = []
        for j, ol in enumerate(dr.outlines):
            b = dr.feed.box_of(t, ol)
            if b is not None:
                out.append((j, b))
        return out

    return boxes


def test_truth_boxes_confirm_the_geometric_candidates(drive: Drive, camera_run: Run) -> None:
    run = _run(drive, boxes=_truth_boxes(drive))
    pipe = run.pipe
    assert pipe.camera is not None
    assert _lidar_view(run.scan_obs) == _lidar_view(camera_run.scan_obs)  # boxes change no LiDAR measurement
    base = {o.track_id: o for o in camera_run.scan_obs if o.status == "final"}
    confirmed = 0
    for o in (o for o in run.scan_obs if o.status == "final"):
        j = drive.pothole_of(o)
        assert j is not None
        # the boxes of this pothole that came while its geometric candidate existed (after its first observation)
        first = next(i for i, e in enumerate(run.log) if e[0] == "obs" and e[1] == o.track_id)
        n_boxes = sum(1 for e in run.log[first:] if e[0] == "box" and e[1] == j)
        cand = next(c for c in pipe.candidates.items if c.track_id == o.track_id)
        assert cand.box_support == n_boxes
        b = base[o.track_id]
        if n_boxes:
            confirmed += 1
            assert o.method == "profile+box" and b.method == "profile"
            assert o.confidence == pytest.approx(min(1.0, b.confidence + 0.15), abs=1.5e-3)
        else:
            assert o.method == "profile" and o.confidence == b.confidence
    assert confirmed >= 2  # the potholes first seen by the LiDAR beyond the warm-up
    assert pipe.camera.boxes_confirmed == sum(c.box_support for c in pipe.candidates.items) >= 2
    # the boxes before a candidate existed became camera-only candidates on the pothole (near ones: within 0.8 m)
    assert run.box_obs
    for o, fs in run.box_obs:
        assert o.method in ("camera-only", "box-kmeans") and o.track_id >= 100_000 and o.status == "provisional"
        assert o.newest_frame_stamp_ns == fs and o.confidence < min(x.confidence for x in base.values())
        e, n = drive.world(o)
        p = min(drive.d.surface.potholes, key=lambda p: math.hypot(p.cx - e, p.cy - n))
        if _ahead(drive, fs, p.cx, p.cy) < 12.0:
            assert math.hypot(p.cx - e, p.cy - n) < 0.8, (drive.feed.drive_time(fs), p.spec.id, o.method)
        if o.method == "box-kmeans":  # a hole measured in the box: as deep as reported, not deeper than the truth
            assert o.depth_max_m is not None
            assert BOX_REPORT_DEPTH_M <= o.depth_max_m <= p.spec.depth_m + 0.015
        else:
            assert o.depth_max_m is None and o.area_m2 is None


def _ahead(dr: Drive, stamp_ns: int, e: float, n: float) -> float:
    """How far ahead of the vehicle a world point is at a frame's time."""
    p = dr.d.traj.pose(dr.feed.drive_time(stamp_ns))
    yaw = float(p.yaw[0])
    return math.cos(yaw) * (e - float(p.x[0])) + math.sin(yaw) * (n - float(p.y[0]))


FLAT_ST = (23.0, -1.2)  # between the first pothole (s 18) and the manhole (s 26.7), 0.6 m left of the lane centre
FLAT_HALF_M = 0.3


def test_a_box_on_flat_road_is_a_camera_only_candidate(drive: Drive, camera_run: Run) -> None:
    d = drive.d
    road = d.surface.road
    s0, t0 = FLAT_ST
    ce, cn = (float(v) for v in road.point(s0, t0))
    feats: list[Pothole | Distractor] = [*d.surface.potholes, *d.surface.distractors]
    for f in feats:  # the patch is bare road
        assert math.hypot(f.cx - ce, f.cy - cn) > 1.5 + max(f.spec.length_m, f.spec.width_m) / 2
    ss, tt = np.meshgrid([s0 - FLAT_HALF_M, s0 + FLAT_HALF_M], [t0 - FLAT_HALF_M, t0 + FLAT_HALF_M])
    px, py = road.point(ss.ravel(), tt.ravel())
    patch = np.column_stack([px, py, d.surface.base_height(px, py)])
    assert np.ptp(d.surface.height(px, py) - d.surface.base_height(px, py)) < 0.01  # no feature under it

    def boxes(t: float) -> list[tuple[int, Box]]:
        b = drive.feed.box_of(t, patch)
        return [] if b is None else [(-1, b)]

    run = _run(drive, boxes=boxes)
    assert run.pipe.camera is not None
    assert _lidar_view(run.scan_obs) == _lidar_view(camera_run.scan_obs)
    n_boxes = sum(1 for e in run.log if e[0] == "box")
    assert n_boxes >= 8 and len(run.box_obs) == n_boxes and run.pipe.camera.boxes_confirmed == 0
    assert len({o.track_id for o, _ in run.box_obs}) == 1  # one place: one camera-only candidate
    for o, fs in run.box_obs:
        assert o.pipeline == "fusion" and o.status == "provisional" and o.track_id >= 100_000
        assert o.method in ("camera-only", "box-kmeans") and o.newest_frame_stamp_ns == fs
        e, n = drive.world(o)
        assert math.hypot(e - ce, n - cn) < 1.0, (drive.feed.drive_time(fs), e - ce, n - cn)
        assert o.depth_max_m is None or o.depth_max_m < 0.010, (drive.feed.drive_time(fs), o.depth_max_m)
        assert o.confidence <= 0.3 if o.depth_max_m is None else o.confidence <= 0.45
    # no geometric candidate there
    assert all(math.hypot(e - ce, n - cn) > 1.5 for e, n in map(drive.world, run.scan_obs))


STOP_S = 1.0  # the camera's last frame comes before this drive time


def test_camera_stops_mid_drive(drive: Drive, camera_run: Run) -> None:
    run = _run(drive, stop_s=STOP_S)
    stop_ns = drive.d.start_ns + round(STOP_S * 1e9)
    buffer_ns = drive.d.cfg.fusion.frame_buffer_s * 1e9
    assert run.fed and max(run.fed) < stop_ns and len(run.fed) < len(camera_run.fed) / 3
    # the LiDAR goes on as before
    assert _lidar_view(run.scan_obs) == _lidar_view(camera_run.scan_obs)
    after = [o for o in run.scan_obs if o.stamp_ns > stop_ns]
    assert len(after) >= 4 and sum(o.status == "final" for o in after) == 3
    full = {o.track_id: o for o in camera_run.scan_obs if o.status == "final"}
    stale = covered = 0
    for o in after:
        if o.status == "provisional" or o.stamp_ns - stop_ns > buffer_ns:
            # the newest frame is older than the buffer: no evidence rather than a view from far back
            assert o.evidence_jpeg is None and o.newest_frame_stamp_ns is None
            stale += o.status == "final"
            continue
        if o.evidence_jpeg is None:
            continue
        fs = o.newest_frame_stamp_ns
        assert fs is not None and fs in run.fed and 0 < o.stamp_ns - fs <= buffer_ns
        j = drive.pothole_of(o)
        assert j is not None and drive.feed.box_of(drive.feed.drive_time(fs), drive.outlines[j]) is not None
        assert _truth_area_px(drive, j, fs) >= MIN_AREA_PX
        _decode(o.evidence_jpeg)
        covered += 1
        f = full[o.track_id]
        if f.newest_frame_stamp_ns is not None and f.newest_frame_stamp_ns < stop_ns:
            assert o.evidence_jpeg == f.evidence_jpeg  # the same frame would have won anyway
    assert stale >= 1 and covered >= 1  # finals soon after the stop still have the last frames, later ones none
    # what the buffer still holds after the camera stopped is bounded by time, not kept for ever
    assert run.pipe.camera is not None and len(run.pipe.camera.frames.frames) == 0
