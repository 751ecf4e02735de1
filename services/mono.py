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

import numpy as np

from edge import keys
from edge.bus import Received
from edge.config import Config
from edge.messages import CameraFrame, DetectionBoxes, Observation, VehicleSpeed
from edge.messages.frame_decode import FrameDecodeError, frame_image
from edge.processes import process_name
from edge.runtime import Process, run_process
from services.mono_pipeline.depth_source import DepthError
from services.mono_pipeline.observation import to_observation
from services.mono_pipeline.pipeline import MonoPipeline

log = logging.getLogger("services.mono")

PROCESS = process_name("mono")
RECV_TIMEOUT_S = 0.2
BOX_WAIT_S = 0.05  # how long a frame waits for its detector boxes when the detector is running


class MonoService:
    def __init__(self, proc: Process, pipe: MonoPipeline) -> None:
        self.proc = proc
        self.pipe = pipe
        cfg = proc.cfg
        bus = proc.require_bus()
        cam = cfg.mono.camera
        # frames wait; speed, then boxes, are handled before each frame (and while a frame waits for its boxes)
        self.inbox = bus.inbox(CameraFrame)
        frames = keys.camera_frame(proc.vehicle, cam)
        self.inbox.primary(frames, latest=True, depth=cfg.mono.max_gap_frames + 2)  # the newest few: earlier too
        for n in cfg.can:
            self.inbox.side(keys.vehicle_speed(proc.vehicle, n), VehicleSpeed, self.on_speed, depth=256)
        self.inbox.side(keys.detector_boxes(proc.vehicle, cam), DetectionBoxes, self.on_boxes, depth=64)
        self.pub = bus.publisher(keys.observation(proc.vehicle, "mono"), Observation, latest=False)
        self.detector_on = cfg.detector.enabled and bool(cfg.detector.model)
        self.box_cache: OrderedDict[int, np.ndarray] = OrderedDict()
        self.seq = 0
        self.method = f"wireframe-{cfg.mono.depth}"
        self.ms: list[float] = []
        self._last_status = 0.0
        self.last_frame_seq: int | None = None
        self.last_clock = "host"

    def on_speed(self, r: Received[VehicleSpeed]) -> None:
        self.pipe.push_speed(r.msg.stamp_ns, r.msg.speed_mps, r.msg.yaw_rate_rps)
        self.proc.health.input("speed")

    def on_boxes(self, rb: Received[DetectionBoxes]) -> None:
        self.proc.health.input("boxes")
        try:
            self.box_cache[rb.msg.stamp_ns] = rb.msg.boxes.to_numpy().reshape(-1, 4)
        except ValueError as exc:
            self.proc.health.error("boxes", f"{rb.key}: {exc}")
        while len(self.box_cache) > 32:
            self.box_cache.popitem(last=False)

    def boxes_for(self, stamp_ns: int) -> np.ndarray | None:
        """The detector's boxes of the frame at ``stamp_ns``, waiting up to BOX_WAIT_S for them to arrive."""
        if not self.detector_on:
            return None
        self.inbox.drain_until(lambda: stamp_ns in self.box_cache, BOX_WAIT_S)
        return self.box_cache.get(stamp_ns)

    def handle(self, frame: CameraFrame) -> None:
        self.proc.health.input("frames")
        self.last_clock = frame.clock
        try:
            img = frame_image(frame)
        except FrameDecodeError as exc:
            self.proc.health.error("frame", str(exc))
            log.warning("bad frame source=%s seq=%d error=%s", exc.source, exc.seq, exc.reason)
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
                source=PROCESS,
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
            got = self.inbox.next(RECV_TIMEOUT_S)
            if got is not None:
                newer = [r.msg for r in self.inbox.buffered()]
                self.count_skipped([got.msg, *newer])
                for older in [got.msg, *newer][:-1]:  # not processed (busy) but kept as earlier frames
                    try:
                        self.pipe.remember(frame_image(older), older.stamp_ns)
                    except FrameDecodeError as exc:
                        self.proc.health.error("frame", str(exc))
                    self.proc.health.input("frames_not_processed")
                self.inbox.drain()
                self.handle(([got.msg, *newer])[-1])
            for last_error, n in self.inbox.new_decode_errors():
                self.proc.health.error("decode", last_error, n)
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
                source=PROCESS,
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

        setup_logging(PROCESS, level)
        log.error("mono not started: %s", exc)
        return 1

    def worker(proc: Process) -> None:
        MonoService(proc, pipe).loop()

    return run_process(PROCESS, cfg, worker, log_level=level)
