"""`pothole service detector`: camera frames in, DetectionBoxes out (one detector run per frame, shared by
fusion and mono).

Subscribes to ``keys.camera_frame(vehicle, detector.camera)`` latest-wins (a slow detector drops frames, it
never builds a queue) and publishes ``DetectionBoxes`` on ``keys.detector_boxes`` with the frame's stamp_ns,
clock, recv_mono_ns and seq (as frame_seq). ``detector.every_k`` > 1 runs the model on every k-th frame only;
``skipped_frames`` on each message counts the frames since the previous message that got no run (by every_k
or dropped because the detector was busy), and health says both.

With ``detector.enabled = false`` or no ``detector.model`` the service does not start: it logs one line and
exits with status 0 (fusion and mono then work without boxes). A model that cannot be loaded is an error:
exit status 1 with the reason.
"""

from __future__ import annotations

import argparse
import logging
import time
from collections import deque

import numpy as np

from edge import keys
from edge.config import Config
from edge.detect import Detections, ModelError, OnnxDetector
from edge.detect.model_path import resolve_model
from edge.detect.tiling import Tile, detect_tiled, road_tiles
from edge.logs import setup_logging
from edge.messages import Array, CameraFrame, DetectionBoxes
from edge.messages.frame_decode import FrameDecodeError, frame_image
from edge.processes import process_name
from edge.runtime import Process, run_process

log = logging.getLogger("services.detector")

PROCESS = process_name("detector")
RECV_TIMEOUT_S = 0.2
WINDOW = 100  # frames over which the drop fraction is judged
BEHIND_FRACTION = 0.2


class DetectorService:
    def __init__(self, proc: Process, det: OnnxDetector) -> None:
        cfg = proc.cfg.detector
        self.proc = proc
        self.det = det
        self.camera = cfg.camera
        self.every_k = max(1, cfg.every_k)
        self.tiles_n = cfg.tiles
        self.band = (cfg.tile_top, cfg.tile_bottom)
        bus = proc.require_bus()
        self.inbox = bus.inbox(CameraFrame)
        self.inbox.primary(keys.camera_frame(proc.vehicle, self.camera), latest=True)  # a slow run drops frames
        self.pub = bus.publisher(keys.detector_boxes(proc.vehicle, self.camera), DetectionBoxes, latest=False)
        self.seq = 0
        self.received = 0
        self.last_frame_seq: int | None = None
        self.skipped = 0  # since the last published message
        self.history: deque[int] = deque(maxlen=WINDOW)  # 1 = run, 0 = dropped while busy, per frame
        self.ms: deque[float] = deque(maxlen=50)
        self._tiles: tuple[tuple[int, int], list[Tile]] | None = None
        self._last_status = 0.0

    def tiles_for(self, width: int, height: int) -> list[Tile]:
        if self.tiles_n <= 0:
            return []
        if self._tiles is None or self._tiles[0] != (width, height):
            self._tiles = ((width, height), road_tiles(width, height, self.tiles_n, *self.band))
        return self._tiles[1]

    def mode(self) -> str:
        runs = "every frame" if self.every_k == 1 else f"every {self.every_k}-th frame (detector.every_k)"
        tiles = f" + {self.tiles_n} road tiles" if self.tiles_n else ""
        return f"model {self.det.name}, {self.det.input_size} px{tiles}, {runs}"

    def update_status(self) -> None:
        now = time.monotonic()
        if now - self._last_status < 1.0:
            return
        self._last_status = now
        dropped = self.history.count(0)
        frac = dropped / len(self.history) if self.history else 0.0
        ms = float(np.median(self.ms)) if self.ms else 0.0
        text = f"{self.mode()}; {ms:.1f} ms per run; {dropped} of the last {len(self.history)} frames dropped busy"
        if frac > BEHIND_FRACTION:
            self.proc.health.set_state("degraded", f"cannot keep up with the camera: {text}; raise detector.every_k")
        else:
            self.proc.health.set_state("ok", text)

    def handle(self, frame: CameraFrame) -> None:
        self.received += 1
        self.proc.health.input("frames")
        if self.last_frame_seq is not None and frame.seq > self.last_frame_seq + 1:
            gap = frame.seq - self.last_frame_seq - 1
            self.skipped += gap
            self.history.extend([0] * min(gap, WINDOW))
            self.proc.health.input("frames_dropped_busy", min(gap, WINDOW))
        self.last_frame_seq = frame.seq
        if (self.received - 1) % self.every_k:
            self.skipped += 1
            self.proc.health.input("frames_skipped_every_k")
            return
        self.history.append(1)
        try:
            img = frame_image(frame)
        except FrameDecodeError as exc:
            self.proc.health.error("frame", str(exc))
            log.warning("bad frame source=%s seq=%d error=%s", exc.source, exc.seq, exc.reason)
            return
        t0 = time.perf_counter()
        tiles = self.tiles_for(img.shape[1], img.shape[0])
        try:
            dets: Detections = detect_tiled(self.det, img, tiles) if tiles else self.det.detect(img)
        except Exception as exc:  # onnxruntime raises its own exception types; one bad run must not stop us
            self.proc.health.error("detect", f"frame seq {frame.seq}: {exc}")
            log.warning("detector run failed seq=%d error=%s", frame.seq, exc)
            return
        self.ms.append((time.perf_counter() - t0) * 1e3)
        msg = DetectionBoxes(
            stamp_ns=frame.stamp_ns,
            recv_mono_ns=frame.recv_mono_ns,
            seq=self.seq,
            source=PROCESS,
            clock=frame.clock,
            frame_seq=frame.seq,
            width=frame.width,
            height=frame.height,
            boxes=Array.from_numpy(dets.boxes.astype(np.float32)),
            scores=Array.from_numpy(dets.scores.astype(np.float32)),
            classes=Array.from_numpy(dets.classes.astype(np.int32)),
            model=self.det.name,
            skipped_frames=self.skipped,
        )
        self.pub.put(msg)
        self.seq += 1
        self.skipped = 0
        self.proc.health.output("boxes")

    def loop(self) -> None:
        log.info("detector running camera=%s %s", self.camera, self.mode())
        self.proc.health.set_device("model loaded")
        self.proc.health.set_state("ok", self.mode())
        while self.proc.running:
            self.proc.progress()
            got = self.inbox.next(RECV_TIMEOUT_S)
            if got is not None:
                self.handle(got.msg)
            for last_error, n in self.inbox.new_decode_errors():
                self.proc.health.error("decode", last_error, n)
            self.update_status()


def load_detector(cfg: Config) -> OnnxDetector:
    d = cfg.detector
    return OnnxDetector(
        resolve_model(d.model),
        input_size=d.input_size,
        confidence=d.confidence,
        iou=d.iou,
        layout=d.layout,
        threads=d.threads,
    )


def run(cfg: Config, args: argparse.Namespace) -> int:
    level = getattr(args, "log_level", "INFO")
    if not cfg.detector.enabled or not cfg.detector.model:
        setup_logging(PROCESS, level)
        why = "detector.enabled is false" if not cfg.detector.enabled else "no detector.model is configured"
        log.info("detector not started: %s (fusion and mono run without boxes)", why)
        return 0
    try:
        det = load_detector(cfg)
    except ModelError as exc:
        setup_logging(PROCESS, level)
        log.error("detector not started: %s", exc)
        return 1

    def worker(proc: Process) -> None:
        DetectorService(proc, det).loop()

    return run_process(PROCESS, cfg, worker, log_level=level)
