"""The camera-only pipeline per frame: frame history and speed, the earlier frame for motion depth, ROIs
(detector boxes or motion-depth candidates), analysis per ROI, tracks. Pure: no bus, no clock."""

from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass, field

import cv2
import numpy as np

from edge.config.schema import CameraConfig, MonoConfig
from services.mono_pipeline.analyse import Measurement, analyse
from services.mono_pipeline.camera_model import CameraModel
from services.mono_pipeline.depth_motion import MotionDepth, frame_gap
from services.mono_pipeline.depth_source import DepthError, DepthSource, FramePair
from services.mono_pipeline.motion import PlanarMotion
from services.mono_pipeline.observation import Status, Track, TrackSet
from services.mono_pipeline.roi import boxes_from_detector, candidates, road_band

MAX_SPEED_AGE_NS = 1_000_000_000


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
        self.fps = cam_cfg.fps
        self.source = source if source is not None else make_source(cfg, self.cam)
        self.band_source = MotionDepth(self.cam, preset="medium", max_crop_px=4096)
        self.band_source.flow.setPatchSize(6)
        self.band_source.flow.setPatchStride(3)
        self.band_source.flow.setVariationalRefinementIterations(0)
        self.band = road_band(self.cam, cfg.candidate_near_m, cfg.candidate_far_m, cfg.candidate_half_width_m)
        bottom = self.cam.ground(np.array([cam_cfg.width / 2]), np.array([cam_cfg.height - 1.0]), 0.0)[0, 0]
        self.final_x_m = float(bottom) if np.isfinite(bottom) else 3.0
        self.tracks = TrackSet(cfg.gate_m, cfg.min_hits, cfg.max_missed_frames, self.final_x_m)
        self.frames: deque[tuple[int, np.ndarray]] = deque(maxlen=cfg.max_gap_frames + 3)
        self.speed: tuple[int, float, float] | None = None  # stamp_ns, m/s, rad/s
        self.last_stamp_ns: int | None = None
        self.frame_count = 0

    def push_speed(self, stamp_ns: int, speed_mps: float, yaw_rate_rps: float | None) -> None:
        self.speed = (stamp_ns, speed_mps, yaw_rate_rps or 0.0)

    def speed_at(self, stamp_ns: int) -> tuple[float, float] | None:
        if self.speed is None or abs(stamp_ns - self.speed[0]) > MAX_SPEED_AGE_NS:
            return None
        return self.speed[1], self.speed[2]

    def earlier_frame(self, stamp_ns: int, speed: float) -> tuple[int, np.ndarray] | None:
        gap = frame_gap(speed, self.fps, self.cfg.baseline_m, self.cfg.max_gap_frames)
        target = stamp_ns - gap * 1e9 / self.fps
        older = [f for f in self.frames if f[0] < stamp_ns]
        if not older:
            return None
        best = min(older, key=lambda f: abs(f[0] - target))
        return best if abs(best[0] - target) < 0.75 * 1e9 / self.fps * max(1, gap) else None

    def remember(self, bgr: np.ndarray, stamp_ns: int) -> None:
        """Keep a frame that is not processed (dropped while busy) as a possible earlier frame."""
        gray = cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY) if bgr.ndim == 3 else bgr
        self.frames.append((stamp_ns, gray))

    def process(self, bgr: np.ndarray, stamp_ns: int, boxes: np.ndarray | None = None) -> FrameResult:
        t0 = time.perf_counter()
        gray = cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY) if bgr.ndim == 3 else bgr
        res = FrameResult([])
        sp = self.speed_at(stamp_ns)
        if self.last_stamp_ns is not None and sp is not None:
            dt = (stamp_ns - self.last_stamp_ns) / 1e9
            if 0 < dt < 2.0:
                self.tracks.predict(PlanarMotion.from_speed(sp[0], sp[1], dt))
        self.last_stamp_ns = stamp_ns
        found: list[Measurement] = []
        pair = FramePair(gray, stamp_ns, bgr=bgr if bgr.ndim == 3 else None)
        if self.source.needs_earlier or boxes is None:
            prev = self.earlier_frame(stamp_ns, sp[0]) if sp is not None else None
            if prev is not None and sp is not None:
                pair.earlier, pair.earlier_stamp_ns = prev[1], prev[0]
                pair.motion = PlanarMotion.from_speed(sp[0], sp[1], (stamp_ns - prev[0]) / 1e9)
        rois = []
        if boxes is not None:
            rois = boxes_from_detector(boxes, gray.shape[1], gray.shape[0], self.cfg.max_rois)
            res.roi_source = "boxes"
        elif pair.motion is not None and self.band is not None and sp is not None and sp[0] > 0.2 and (
            self.frame_count % max(1, self.cfg.candidate_every_k) == 0
        ):
            try:
                bp = self.band_source.patch(pair, self.band, scale=self.cfg.candidate_scale, ring=False)
                rois = candidates(bp, self.cam, self.cfg.candidate_min_depth_m, self.cfg.candidate_min_size_m,
                                  self.cfg.max_rois)  # fmt: skip
                res.roi_source = "motion-candidates"
            except DepthError as exc:
                res.errors.append(f"road band: {exc}")
        res.rois = len(rois)
        if not self.source.needs_earlier or pair.motion is not None:
            for box in rois:
                try:
                    m = analyse(self.source.patch(pair, box), self.cam, self.cfg, stamp_ns, pair.earlier_stamp_ns,
                                box, bgr if bgr.ndim == 3 else None)  # fmt: skip
                except DepthError as exc:
                    res.errors.append(f"ROI {box}: {exc}")
                    continue
                if m is not None:
                    found.append(m)
        res.measured = len(found)
        res.published = self.tracks.update(found, stamp_ns)
        self.frames.append((stamp_ns, gray))
        self.frame_count += 1
        res.ms = (time.perf_counter() - t0) * 1e3
        return res

    def flush(self) -> list[tuple[Track, Status]]:
        return self.tracks.flush()
