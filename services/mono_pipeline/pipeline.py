"""The camera-only pipeline per frame: frame history and odometry, the earlier frame for motion depth (chosen
by the distance driven, from the frames held: any frame rate), ROIs (detector boxes or motion-depth candidates),
analysis per ROI, tracks. Pure: no bus, no clock."""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import cv2
import numpy as np

from edge.config.schema import CameraConfig, MonoConfig
from services.mono_pipeline.analyse import Measurement, analyse
from services.mono_pipeline.band import BandSearch, BandSettings
from services.mono_pipeline.camera_model import CameraModel
from services.mono_pipeline.depth_motion import MotionDepth
from services.mono_pipeline.depth_source import Box, DepthError, DepthSource, FramePair
from services.mono_pipeline.earlier import choose_earlier
from services.mono_pipeline.observation import Status, Track, TrackSet, predicted_outline
from services.mono_pipeline.odometry import Odometry
from services.mono_pipeline.roi import boxes_from_detector, clip_box, merge_boxes
from services.mono_pipeline.second_look import second_look

MAX_SPEED_AGE_S = 1.0  # a speed sample further than this from a frame's stamp does not tell its motion
HORIZON_MARGIN_PX = 8  # rows above the horizon are never looked at: the grey image starts this far above it
TENTATIVE_FRAMES = 2  # a track measured once gets an ROI for this many frames after


@dataclass
class FrameResult:
    published: list[tuple[Track, Status]]
    rois: int = 0
    measured: int = 0
    roi_source: str = ""  # "boxes", "motion-candidates" or "" (no ROI work this frame)
    errors: list[str] = field(default_factory=list)
    ms: float = 0.0


def make_source(cfg: MonoConfig, cam: CameraModel) -> DepthSource:
    if cfg.depth == "motion":
        md = MotionDepth(cam)
        md.flow.setPatchSize(cfg.flow_patch_px)
        md.flow.setPatchStride(cfg.flow_stride_px)
        md.flow.setGradientDescentIterations(30)
        md.flow.setVariationalRefinementIterations(0)
        return md
    if cfg.depth == "onnx":
        from services.mono_pipeline.depth_onnx import OnnxDepth

        return OnnxDepth(cfg.depth_model, cfg.onnx_output, cfg.onnx_threads)
    raise DepthError(f"mono.depth = {cfg.depth!r} is not implemented yet (motion, onnx)")


class MonoPipeline:
    def __init__(self, cfg: MonoConfig, cam_cfg: CameraConfig, source: DepthSource | None = None) -> None:
        self.cfg = cfg
        self.cam = CameraModel.from_config(cam_cfg)
        self.source = source if source is not None else make_source(cfg, self.cam)
        try:
            self.band: BandSearch | None = BandSearch(
                self.cam,
                BandSettings(
                    cfg.candidate_near_m,
                    cfg.candidate_far_m,
                    cfg.candidate_half_width_m,
                    cfg.candidate_scale,
                    cfg.candidate_min_depth_m,
                    cfg.candidate_min_size_m,
                    cfg.max_rois,
                    min_z=cfg.candidate_min_z,
                    paint_dn=cfg.candidate_paint_dn,
                ),
            )
        except DepthError:
            self.band = None
        bottom = self.cam.ground(np.array([cam_cfg.width / 2]), np.array([cam_cfg.height - 1.0]), 0.0)[0, 0]
        self.final_x_m = float(bottom) if np.isfinite(bottom) else 3.0
        self.tracks = TrackSet(cfg.gate_m, cfg.min_hits, cfg.max_missed_frames, self.final_x_m)
        self.frames: deque[tuple[int, np.ndarray]] = deque(maxlen=cfg.max_gap_frames + 3)
        self.odo = Odometry(max_age_s=MAX_SPEED_AGE_S)
        self.last_stamp_ns: int | None = None
        self.frame_count = 0
        self.second_looks = 0  # second looks at tracks measured once (second_look.py), how many measured it
        self.second_look_hits = 0
        horizon = self.cam.project(self.cam.centre_v[None, :] + np.array([[1000.0, 0.0, 0.0]]))[0, 1]
        self.road_top = int(np.clip(horizon - HORIZON_MARGIN_PX, 0, cam_cfg.height)) if np.isfinite(horizon) else 0

    def push_speed(self, stamp_ns: int, speed_mps: float, yaw_rate_rps: float | None) -> None:
        self.odo.push(stamp_ns, speed_mps, yaw_rate_rps)

    def speed_at(self, stamp_ns: int) -> tuple[float, float] | None:
        return self.odo.speed_at(stamp_ns)

    def distance_at(self, stamp_ns: int) -> float | None:
        """The odometry's distance travelled at ``stamp_ns`` (m; None where no speed covers it)."""
        return self.odo.distance_at(stamp_ns)

    def wanted_earlier(self, stamp_ns: int, stamps: list[int]) -> int | None:
        """Of the frames offered (``stamps``, not held yet), the one to :meth:`remember` before processing the
        frame at ``stamp_ns``: the best earlier frame when it is one of them, else None (a held frame is as good,
        or none fits). Lets the service decode only the one frame it will use."""
        best = choose_earlier(
            stamp_ns, [f[0] for f in self.frames] + stamps, self.odo, self.cfg.baseline_m, self.cfg.max_baseline_m
        )
        return best if best is not None and best in stamps else None

    def earlier_frame(self, stamp_ns: int) -> tuple[int, np.ndarray] | None:
        """The held frame to pair with the frame at ``stamp_ns`` (services/mono_pipeline/earlier.py)."""
        best = choose_earlier(
            stamp_ns, [f[0] for f in self.frames], self.odo, self.cfg.baseline_m, self.cfg.max_baseline_m
        )
        return next((f for f in self.frames if f[0] == best), None) if best is not None else None

    def gray(self, bgr: np.ndarray) -> np.ndarray:
        """The grey image of the road: rows above the horizon (never looked at) left black."""
        if bgr.ndim == 2:
            return bgr
        out = np.zeros(bgr.shape[:2], np.uint8)
        out[self.road_top :] = cv2.cvtColor(bgr[self.road_top :], cv2.COLOR_BGR2GRAY)
        return out

    def remember(self, bgr: np.ndarray, stamp_ns: int) -> None:
        """Keep a frame that is not processed (shed) as a possible earlier frame."""
        self.frames.append((stamp_ns, self.gray(bgr)))

    def process(self, bgr: np.ndarray, stamp_ns: int, boxes: np.ndarray | None = None) -> FrameResult:
        t0 = time.perf_counter()
        gray = self.gray(bgr)
        res = FrameResult([])
        sp = self.speed_at(stamp_ns)
        if self.last_stamp_ns is not None and 0 < stamp_ns - self.last_stamp_ns < 2_000_000_000:
            step = self.odo.motion(self.last_stamp_ns, stamp_ns)
            if step is not None:
                self.tracks.predict(step)
                if self.band is not None:
                    self.band.carry(step)
        self.last_stamp_ns = stamp_ns
        found: list[Measurement] = []
        pair = FramePair(gray, stamp_ns, bgr=bgr if bgr.ndim == 3 else None)
        if self.source.needs_earlier or boxes is None:
            prev = self.earlier_frame(stamp_ns)
            if prev is not None:
                pair.earlier, pair.earlier_stamp_ns = prev[1], prev[0]
                pair.motion = self.odo.motion(prev[0], stamp_ns)
        rois: list[Box] = []
        if boxes is not None:
            rois = boxes_from_detector(boxes, gray.shape[1], gray.shape[0], self.cfg.max_rois)
            res.roi_source = "boxes"
        elif pair.motion is not None and sp is not None and sp[0] > 0.2:
            found_boxes: list[Box] = []
            if self.band is not None and self.frame_count % max(1, self.cfg.candidate_every_k) == 0:
                try:
                    found_boxes = [c.box for c in self.band.search(pair)]
                except DepthError as exc:
                    res.errors.append(f"road band: {exc}")
            # confirmed tracks first, then the band's candidates, then tentative tracks (seen once, lately)
            rois = merge_boxes(self.track_boxes(True) + found_boxes + self.track_boxes(False), self.cfg.max_rois)
            res.roi_source = "motion-candidates"
        res.rois = len(rois)
        if not self.source.needs_earlier or pair.motion is not None:
            for box in rois:
                try:
                    m = analyse(
                        self.source.patch(pair, box),
                        self.cam,
                        self.cfg,
                        stamp_ns,
                        pair.earlier_stamp_ns,
                        box,
                        bgr if bgr.ndim == 3 else None,
                    )
                except DepthError as exc:
                    res.errors.append(f"ROI {box}: {exc}")
                    continue
                if m is not None:
                    found.append(m)
        res.measured = len(found)
        res.published = self.tracks.update(found, stamp_ns, self.second_look(stamp_ns))
        self.frames.append((stamp_ns, gray))
        self.frame_count += 1
        res.ms = (time.perf_counter() - t0) * 1e3
        return res

    def second_look(self, stamp_ns: int) -> Callable[[Track], Measurement | None] | None:
        """A track measured once that leaves the view, measured in another frame held (motion depth only: it
        needs the frames held and their earlier frames)."""
        if not self.source.needs_earlier:
            return None

        def again(t: Track) -> Measurement | None:
            got = second_look(
                predicted_outline(t),
                stamp_ns,
                t.last_stamp_ns,
                self.frames,
                self.odo,
                self.cam,
                self.source,
                self.cfg,
                self.final_x_m,
            )
            self.second_looks += 1
            self.second_look_hits += got is not None
            return got

        return again

    def track_boxes(self, confirmed: bool) -> list[Box]:
        """The outlines of the confirmed (or the tentative: seen once, in the last TENTATIVE_FRAMES frames) open
        tracks predicted into the current frame, as padded image boxes (nearest first): a pothole found once is
        measured in every frame after, between band searches too."""
        out: list[tuple[float, Box]] = []
        for t in self.tracks.tracks:
            if self.tracks.confirmed(t) != confirmed or (not confirmed and t.missed >= TENTATIVE_FRAMES):
                continue
            ol = t.best.outline_m.astype(np.float64) + np.subtract(t.position_m, t.best.position_m)
            if ol.shape[0] < 3 or t.position_m[0] < self.final_x_m:
                continue
            c = ol.mean(axis=0)
            ol = c + 1.4 * (ol - c)
            uv = self.cam.project(np.column_stack([ol, np.zeros(len(ol))]))
            if not np.all(np.isfinite(uv)):
                continue
            b = clip_box(
                (uv[:, 0].min(), uv[:, 1].min(), uv[:, 0].max(), uv[:, 1].max()), self.cam.width, self.cam.height
            )
            if b is not None:
                out.append((t.position_m[0], b))
        out.sort(key=lambda x: x[0])
        return [b for _, b in out]

    def flush(self) -> list[tuple[Track, Status]]:
        """Every open track final (the end of a drive), those measured once after their second look."""
        look = self.second_look(self.last_stamp_ns) if self.last_stamp_ns is not None else None
        return self.tracks.flush(look)
