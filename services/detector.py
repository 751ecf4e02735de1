"""`pothole service detector`: camera frames in, DetectionBoxes out (one detector run per frame, shared by
fusion and mono).

Subscribes to ``keys.camera_frame(vehicle, detector.camera)`` latest-wins (a slow detector sheds frames, it
never builds a queue) and publishes ``DetectionBoxes`` on ``keys.detector_boxes`` with the frame's stamp_ns,
clock, recv_mono_ns and seq (as frame_seq). ``detector.every_k`` > 1 runs the model on every k-th frame only
(shed by design); frames that came in while a run was busy are shed too (the newest is taken). Health counts
both (services/shedding.py: RealTime received = processed + shed, dropped = frames the camera published that
never arrived, lag) and says what it sheds now: `degraded` "cannot keep up with the camera: ... taking 1 frame
in 4: 130 ms per frame" when busy shedding is more than a fifth of the recent frames. ``skipped_frames`` on each
message counts the camera's frames since the previous message that got no run.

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
from services.shedding import IDLE_S, FrameLedger, service_state

log = logging.getLogger("services.detector")

PROCESS = process_name("detector")
RECV_TIMEOUT_S = 0.2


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
        self.frames = self.inbox.primary(keys.camera_frame(proc.vehicle, self.camera), latest=True)  # sheds
        self.pub = bus.publisher(keys.detector_boxes(proc.vehicle, self.camera), DetectionBoxes, latest=False)
        self.seq = 0
        self.ledger = FrameLedger("frames")
        self.last_frame_mono = time.monotonic()
        self.since_run = 0  # frames seen since the last run (every_k)
        self.last_run_seq: int | None = None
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

    def arrived(self) -> int:
        """Frames that reached the process and wait no more (received read before pending: never too many)."""
        received = self.frames.received
        return received - self.frames.pending()

    def median_ms(self) -> float:
        return float(np.median(self.ms)) if self.ms else 0.0

    def shedding(self) -> str:
        return self.ledger.shedding(self.median_ms(), f"detector.every_k {self.every_k}" if self.every_k > 1 else "")

    def update_status(self) -> None:
        now = time.monotonic()
        if now - self._last_status < 1.0:
            return
        self._last_status = now
        shedding = self.shedding() if now - self.last_frame_mono <= IDLE_S else ""
        rt = self.ledger.realtime(self.arrived(), shedding)
        text = (
            f"{self.mode()}; {self.median_ms():.1f} ms per run; frames received {rt.received}, processed "
            f"{rt.processed}, skipped {rt.shed}, dropped {rt.dropped}" + (f"; {shedding}" if shedding else "")
        )
        self.proc.health.set_state(
            *service_state(self.ledger, now - self.last_frame_mono, text, "raise detector.every_k")
        )
        self.proc.health.set_realtime(rt)

    def take(self, batch: list[CameraFrame]) -> None:
        """Frames out of the subscription at once (oldest first): the newest is run when every_k says so; the
        others are shed (by every_k, or busy: a newer frame was taken instead)."""
        self.ledger.saw([f.seq for f in batch], self.arrived())
        self.proc.health.input("frames", len(batch))
        due = []
        for _ in batch:
            self.since_run += 1
            due.append(self.since_run >= self.every_k)
        run = due[-1]
        for d in due if not run else due[:-1]:
            self.ledger.shed("busy" if run and d else "paced")
            self.proc.health.input("frames_shed_busy" if run and d else "frames_skipped_every_k")
        if run:
            self.since_run = 0
            self.handle(batch[-1])
            self.ledger.took(batch[-1].stamp_ns, time.time_ns())
        self.proc.health.set_realtime(self.ledger.realtime(self.arrived(), self.shedding()))
        self.last_frame_mono = time.monotonic()  # after the work: idle counts from here

    def handle(self, frame: CameraFrame) -> None:
        skipped = frame.seq - self.last_run_seq - 1 if self.last_run_seq is not None else 0
        self.last_run_seq = frame.seq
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
            skipped_frames=max(0, skipped),
        )
        self.pub.put(msg)
        self.seq += 1
        self.proc.health.output("boxes")

    def loop(self) -> None:
        log.info("detector running camera=%s %s", self.camera, self.mode())
        self.proc.health.set_device("model loaded")
        self.proc.health.set_state("ok", self.mode())
        while self.proc.running:
            self.proc.progress()
            got = self.inbox.next(RECV_TIMEOUT_S)
            if got is not None:
                self.take([got.msg, *(r.msg for r in self.inbox.buffered())])
            for last_error, n in self.inbox.new_decode_errors():
                self.proc.health.error("decode", last_error, n)
            self.update_status()
        rt = self.ledger.realtime(self.frames.received, "")
        self.proc.health.set_realtime(rt)
        log.info(
            "detector stopping: frames_received=%d frames_processed=%d frames_skipped=%d frames_dropped=%d "
            "lag_max=%.2fs",
            rt.received,
            rt.processed,
            rt.shed,
            rt.dropped,
            rt.lag_max_s,
        )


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
