"""`pothole service mono` (process "service-mono"): camera frames, detector boxes and speed in; Observations and
the coverage watermark out.

A thin loop around services/mono_pipeline: frames latest-wins (a slow pipeline sheds frames, never queues
them), boxes and speed reliable. At most ``mono.max_fps`` frames a second are processed (the newest frame that is
due; the others are shed by design), fewer when the CPU is short (shed busy: health says "degraded" with what it
takes, "taking 1 frame in 3: 180 ms per frame"). Frames shed are held undecoded; the one the pipeline wants as
the earlier frame for motion depth (by the distance driven since) is decoded. Boxes are used for the frame they
belong to (same stamp) when the detector runs; otherwise the ROIs are motion-depth candidates. Observations are
published on keys.observation(vehicle, "mono"): provisional while a pothole is ahead and improving, final once
when it leaves the view; after each processed frame, and at stop, a Coverage on keys.coverage(vehicle, "mono")
with that frame's stamp (every pothole that had left the view by then has had its final published).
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
from edge.messages import CameraFrame, Coverage, DetectionBoxes, Observation, VehicleSpeed
from edge.messages.frame_decode import FrameDecodeError, frame_image
from edge.processes import process_name
from edge.runtime import Process, run_process
from services.mono_pipeline.depth_source import DepthError
from services.mono_pipeline.observation import to_observation
from services.mono_pipeline.pipeline import MonoPipeline
from services.shedding import IDLE_S, FrameLedger, service_state

log = logging.getLogger("services.mono")

PROCESS = process_name("mono")
RECV_TIMEOUT_S = 0.2
BOX_WAIT_S = 0.05  # how long a frame waits for its detector boxes when the detector is running
PACE_TOLERANCE = 0.75  # a frame is due this fraction of 1 / max_fps after the last one processed (camera jitter)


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
        self.frames = self.inbox.primary(frames, latest=True, depth=cfg.mono.max_gap_frames + 2)  # earlier too
        for n in cfg.can:
            self.inbox.side(keys.vehicle_speed(proc.vehicle, n), VehicleSpeed, self.on_speed, depth=256)
        self.inbox.side(keys.detector_boxes(proc.vehicle, cam), DetectionBoxes, self.on_boxes, depth=64)
        self.pub = bus.publisher(keys.observation(proc.vehicle, "mono"), Observation, latest=False)
        self.cov_pub = bus.publisher(keys.coverage(proc.vehicle, "mono"), Coverage)  # the observations' QoS
        self.detector_on = cfg.detector.enabled and bool(cfg.detector.model)
        self.box_cache: OrderedDict[int, np.ndarray] = OrderedDict()
        self.held: OrderedDict[int, CameraFrame] = OrderedDict()  # frames shed lately, undecoded, by stamp
        self.hold = cfg.mono.max_gap_frames + 3
        self.max_fps = cfg.mono.max_fps
        self.min_interval_ns = round(PACE_TOLERANCE * 1e9 / self.max_fps) if self.max_fps > 0 else 0
        self.ledger = FrameLedger("frames")
        self.last_frame_mono = time.monotonic()
        self.seq = 0
        self.cov_seq = 0
        self.method = f"wireframe-{cfg.mono.depth}"
        self.ms: list[float] = []
        self._last_status = 0.0
        self.last_taken_ns: int | None = None
        self.newest_ns: int | None = None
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

    def arrived(self) -> int:
        """Frames that reached the process and wait no more (received read before pending: never too many)."""
        received = self.frames.received
        return received - self.frames.pending()

    def due(self, stamp_ns: int) -> bool:
        """Is a frame at ``stamp_ns`` due under mono.max_fps: the last one processed long enough before it (or more
        than a second after it: a new recording whose stamps start again)?"""
        if self.last_taken_ns is None:
            return True
        since = stamp_ns - self.last_taken_ns
        return since >= self.min_interval_ns or since < -1_000_000_000

    def take(self, batch: list[CameraFrame]) -> None:
        """Frames out of the subscription at once (oldest first): the newest is processed when it is due, the
        others are shed (by design when not due, busy when a newer one was taken instead) and held."""
        self.ledger.saw([f.seq for f in batch], self.arrived())
        self.proc.health.input("frames", len(batch))
        newest = batch[-1]
        self.newest_ns = newest.stamp_ns if self.newest_ns is None else max(self.newest_ns, newest.stamp_ns)
        take = self.due(newest.stamp_ns)
        for f in batch if not take else batch[:-1]:
            self.ledger.shed("busy" if take and self.due(f.stamp_ns) else "paced")
            self.held[f.stamp_ns] = f
        while len(self.held) > self.hold:
            self.held.popitem(last=False)
        if take:
            self.last_taken_ns = newest.stamp_ns
            self.handle(newest)
            self.ledger.took(newest.stamp_ns, time.time_ns())  # worked through (a bad frame too: its error counted)
        self.proc.health.set_realtime(self.ledger.realtime(self.arrived(), self.shedding()))
        self.last_frame_mono = time.monotonic()  # after the work: idle counts from here

    def offer_earlier(self, stamp_ns: int) -> None:
        """Decode the one held frame the pipeline wants as the earlier frame of the frame at ``stamp_ns``."""
        want = self.pipe.wanted_earlier(stamp_ns, list(self.held))
        if want is None:
            return
        f = self.held.pop(want)
        try:
            self.pipe.remember(frame_image(f), f.stamp_ns)
        except FrameDecodeError as exc:
            self.proc.health.error("frame", str(exc))

    def handle(self, frame: CameraFrame) -> None:
        self.proc.health.input("frames_processed")
        self.last_clock = frame.clock
        try:
            img = frame_image(frame)
        except FrameDecodeError as exc:
            self.proc.health.error("frame", str(exc))
            log.warning("bad frame source=%s seq=%d error=%s", exc.source, exc.seq, exc.reason)
            return
        if self.pipe.speed_at(frame.stamp_ns) is None:
            self.proc.health.input("frames_without_speed")
        self.offer_earlier(frame.stamp_ns)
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
        self.publish_coverage(frame.stamp_ns, frame.clock, frame.recv_mono_ns)

    def publish_coverage(self, stamp_ns: int, clock: str, recv_mono_ns: int) -> None:
        """The watermark: every pothole that had left the view by ``stamp_ns`` has had its final published."""
        d = self.pipe.distance_at(stamp_ns)
        behind = max(0, (self.newest_ns or stamp_ns) - stamp_ns) / 1e9
        self.cov_pub.put(
            Coverage(
                stamp_ns=stamp_ns,
                recv_mono_ns=recv_mono_ns,
                seq=self.cov_seq,
                source=PROCESS,
                clock=clock,  # type: ignore[arg-type]
                pipeline="mono",
                distance_m=0.0 if d is None else round(d, 3),
                behind_s=round(behind, 3),
                last_observation_seq=self.pub.last_seq,
            )
        )
        self.cov_seq += 1

    def median_ms(self) -> float:
        return float(np.median(self.ms)) if self.ms else 0.0

    def shedding(self) -> str:
        return self.ledger.shedding(self.median_ms(), f"mono.max_fps {self.max_fps:g}" if self.max_fps else "")

    def counts(self) -> str:
        rt = self.ledger.realtime(self.arrived(), "")
        return f"frames received {rt.received}, processed {rt.processed}, skipped {rt.shed}, dropped {rt.dropped}"

    def update_status(self) -> None:
        now = time.monotonic()
        if now - self._last_status < 1.0:
            return
        self._last_status = now
        rois = "detector boxes" if self.detector_on else "motion-depth candidates"
        shedding = self.shedding() if now - self.last_frame_mono <= IDLE_S else ""
        text = (
            f"depth {self.pipe.cfg.depth}, ROIs from {rois}, {self.median_ms():.0f} ms per frame, "
            f"{len(self.pipe.tracks.tracks)} tracks; {self.counts()}" + (f"; {shedding}" if shedding else "")
        )
        self.proc.health.set_state(*service_state(self.ledger, now - self.last_frame_mono, text))
        self.proc.health.set_realtime(self.ledger.realtime(self.arrived(), shedding))

    def loop(self) -> None:
        log.info("mono running camera=%s depth=%s max_fps=%g", self.pipe.cfg.camera, self.pipe.cfg.depth, self.max_fps)
        while self.proc.running:
            self.proc.progress()
            got = self.inbox.next(RECV_TIMEOUT_S)
            if got is not None:
                self.take([got.msg, *(r.msg for r in self.inbox.buffered())])
            for last_error, n in self.inbox.new_decode_errors():
                self.proc.health.error("decode", last_error, n)
            self.update_status()
        self.stop()

    def stop(self) -> None:
        """At the end (SIGTERM): every track still open goes out final (the tracker stores on final), then the
        last watermark (nothing more will come), then the final counters."""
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
        self.publish_coverage(self.newest_ns or time.time_ns(), self.last_clock, time.monotonic_ns())
        rt = self.ledger.realtime(self.frames.received, "")
        self.proc.health.set_realtime(rt)
        log.info(
            "mono stopping: %d open tracks published final frames_received=%d frames_processed=%d "
            "frames_skipped=%d frames_dropped=%d lag_max=%.2fs",
            n,
            rt.received,
            rt.processed,
            rt.shed,
            rt.dropped,
            rt.lag_max_s,
        )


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
