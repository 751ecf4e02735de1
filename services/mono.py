"""`pothole service mono` (process "service-mono"): camera frames, detector boxes and speed in; Observations out.

A thin loop around services/mono_pipeline: frames latest-wins (a slow pipeline drops frames, never queues
them), boxes and speed reliable. Boxes are used for the frame they belong to (same stamp) when the detector
runs; otherwise the ROIs are motion-depth candidates. Observations are published on keys.observation(vehicle,
"mono"): provisional while a pothole is ahead and improving, final once when it leaves the view.
"""

from __future__ import annotations

import argparse
import logging
import time
from collections import OrderedDict
from typing import Any

import numpy as np

from edge import keys
from edge.bus import Subscription
from edge.config import Config
from edge.messages import CameraFrame, DetectionBoxes, Observation, VehicleSpeed
from edge.runtime import Process, run_process
from services.detector import FrameError, frame_image
from services.mono_pipeline.depth_source import DepthError
from services.mono_pipeline.observation import to_observation
from services.mono_pipeline.pipeline import MonoPipeline

log = logging.getLogger("services.mono")

PROCESS_NAME = "service-mono"
RECV_TIMEOUT_S = 0.2
BOX_WAIT_S = 0.05  # how long a frame waits for its detector boxes when the detector is running


class MonoService:
    def __init__(self, proc: Process, pipe: MonoPipeline) -> None:
        self.proc = proc
        self.pipe = pipe
        cfg = proc.cfg
        bus = proc.require_bus()
        cam = cfg.mono.camera
        self.frames = bus.subscribe(
            keys.camera_frame(proc.vehicle, cam), CameraFrame, latest=True, depth=cfg.mono.max_gap_frames + 2
        )  # the newest few: earlier frames too
        self.boxes = bus.subscribe(keys.detector_boxes(proc.vehicle, cam), DetectionBoxes, depth=64)
        self.speeds = [bus.subscribe(keys.vehicle_speed(proc.vehicle, n), VehicleSpeed, depth=256) for n in cfg.can]
        self.pub = bus.publisher(keys.observation(proc.vehicle, "mono"), Observation, latest=False)
        self.detector_on = cfg.detector.enabled and bool(cfg.detector.model)
        self.box_cache: OrderedDict[int, np.ndarray] = OrderedDict()
        self.seq = 0
        self.method = f"wireframe-{cfg.mono.depth}"
        self.ms: list[float] = []
        self._last_status = 0.0
        self.last_frame_seq: int | None = None
        self.last_clock = "host"

    def drain_side_inputs(self) -> None:
        for sub in self.speeds:
            for r in sub.drain():
                self.pipe.push_speed(r.msg.stamp_ns, r.msg.speed_mps, r.msg.yaw_rate_rps)
                self.proc.health.input("speed")
        for rb in self.boxes.drain():
            self.proc.health.input("boxes")
            try:
                self.box_cache[rb.msg.stamp_ns] = rb.msg.boxes.to_numpy().reshape(-1, 4)
            except ValueError as exc:
                self.proc.health.error("boxes", f"{rb.key}: {exc}")
            while len(self.box_cache) > 32:
                self.box_cache.popitem(last=False)

    def boxes_for(self, stamp_ns: int) -> np.ndarray | None:
        if not self.detector_on:
            return None
        deadline = time.monotonic() + BOX_WAIT_S
        while stamp_ns not in self.box_cache and time.monotonic() < deadline:
            time.sleep(0.005)
            self.drain_side_inputs()
        return self.box_cache.get(stamp_ns)

    def handle(self, frame: CameraFrame) -> None:
        self.proc.health.input("frames")
        self.last_clock = frame.clock
        try:
            img = frame_image(frame)
        except (FrameError, ValueError) as exc:
            self.proc.health.error("frame", f"{frame.source} seq {frame.seq}: {exc}")
            log.warning("bad frame source=%s seq=%d error=%s", frame.source, frame.seq, exc)
            return
        if self.pipe.speed_at(frame.stamp_ns) is None:
            self.proc.health.input("frames_without_speed")
        try:
            res = self.pipe.process(img, frame.stamp_ns, self.boxes_for(frame.stamp_ns))
        except DepthError as exc:
            self.proc.health.error("depth", f"frame seq {frame.seq}: {exc}")
            return
        log.debug(
            "frame seq=%d stamp=%d rois=%d (%s) measured=%d published=%d %.0f ms",
            frame.seq,
            frame.stamp_ns,
            res.rois,
            res.roi_source,
            res.measured,
            len(res.published),
            res.ms,
        )
        for e in res.errors:
            self.proc.health.error("roi", e)
        self.ms.append(res.ms)
        self.ms = self.ms[-50:]
        for track, status in res.published:
            ob = to_observation(
                track,
                status,
                seq=self.seq,
                source=PROCESS_NAME,
                clock=frame.clock,
                recv_mono_ns=frame.recv_mono_ns,
                method=self.method,
            )
            self.pub.put(ob)
            self.seq += 1
            self.proc.health.output(f"observations_{status}")

    def update_status(self) -> None:
        now = time.monotonic()
        if now - self._last_status < 1.0:
            return
        self._last_status = now
        ms = float(np.median(self.ms)) if self.ms else 0.0
        rois = "detector boxes" if self.detector_on else "motion-depth candidates"
        self.proc.health.set_state(
            "ok",
            f"depth {self.pipe.cfg.depth}, ROIs from {rois}, {ms:.0f} ms per frame, "
            f"{len(self.pipe.tracks.tracks)} tracks",
        )

    def loop(self) -> None:
        log.info("mono running camera=%s depth=%s", self.pipe.cfg.camera, self.pipe.cfg.depth)
        while self.proc.running:
            self.proc.progress()
            self.drain_side_inputs()
            got = self.frames.recv(timeout=RECV_TIMEOUT_S)
            if got is not None:
                newer = [r.msg for r in self.frames.drain()]
                self.count_skipped([got.msg, *newer])
                for older in [got.msg, *newer][:-1]:  # not processed (busy) but kept as earlier frames
                    try:
                        self.pipe.remember(frame_image(older), older.stamp_ns)
                    except (FrameError, ValueError) as exc:
                        self.proc.health.error("frame", f"{older.source} seq {older.seq}: {exc}")
                    self.proc.health.input("frames_not_processed")
                self.drain_side_inputs()
                self.handle(([got.msg, *newer])[-1])
            subs: list[Subscription[Any]] = [self.frames, self.boxes, *self.speeds]
            for sub in subs:
                if sub.decode_errors:
                    self.proc.health.error("decode", sub.last_error, sub.decode_errors)
                    sub.decode_errors = 0
            self.update_status()
        self.publish_open_tracks()

    def count_skipped(self, frames: list[CameraFrame]) -> None:
        """Frames the driver sent that never reached the pipeline (latest-wins dropped them while it was busy):
        gaps in the frame sequence numbers, counted as the input ``frames_skipped``."""
        for f in frames:
            if self.last_frame_seq is not None and f.seq > self.last_frame_seq + 1:
                self.proc.health.input("frames_skipped", f.seq - self.last_frame_seq - 1)
            self.last_frame_seq = f.seq

    def publish_open_tracks(self) -> None:
        """At the end (SIGTERM): every track still open goes out final (the tracker stores on final)."""
        n = 0
        for track, status in self.pipe.flush():
            ob = to_observation(
                track,
                status,
                seq=self.seq,
                source=PROCESS_NAME,
                clock=self.last_clock,
                recv_mono_ns=time.monotonic_ns(),
                method=self.method,
            )
            self.pub.put(ob)
            self.seq += 1
            n += 1
            self.proc.health.output("observations_final")
        log.info("mono stopping: %d open tracks published final", n)


def run(cfg: Config, args: argparse.Namespace) -> int:
    level = getattr(args, "log_level", "INFO")
    if cfg.mono.camera not in cfg.camera:
        logging.getLogger("services.mono").error("mono.camera %r is not a configured camera", cfg.mono.camera)
        return 1
    try:
        pipe = MonoPipeline(cfg.mono, cfg.camera[cfg.mono.camera])
    except DepthError as exc:
        from edge.logs import setup_logging

        setup_logging(PROCESS_NAME, level)
        log.error("mono not started: %s", exc)
        return 1

    def worker(proc: Process) -> None:
        MonoService(proc, pipe).loop()

    return run_process(PROCESS_NAME, cfg, worker, log_level=level)
