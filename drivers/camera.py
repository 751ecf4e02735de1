"""`pothole driver camera --name NAME`: frames from an OpenCV source published as CameraFrame.

The loop opens the source (:mod:`drivers.camera_source`), reads a frame, waits until it is due (sidecar
playback and files are paced; live sources are not), publishes it raw (bgr8) or JPEG-encoded with a
latest-wins publisher (drivers/camera_publish.py: Zenoh DROP, one reused encode buffer, shared memory when the
bus has it; a slow consumer never builds a queue here) and offers it to the recorder when ``record`` is
configured.

Load shedding at the source: when a paced source's next frame is more than ``shed_after_s`` behind its frame
time (this computer cannot decode and publish at the capture rate), the frames whose successor is due as well
are passed over without being retrieved and only the newest due frame is published; the ones left out are
counted as shed, health says ``degraded`` with what is shed and why, and RealTime (unit ``frames``) carries
received / processed / shed / published and the lag of the newest published frame behind its frame time. A
live source hands over its newest frame (V4L2 buffer of 1); what the device drops is not seen here.

Device states in health:

- ``open``: frames flow;
- ``reconnecting``: the source cannot be opened, stopped giving frames or its file vanished/was replaced;
  retried with exponential backoff up to ``reconnect_max_s`` (a file renamed away and back resumes at the
  frame after the last one published; a live stream simply starts again);
- ``ended``: a sidecar-paced file played to its end; the driver stays alive and plays a new file that
  appears at the same path. A file without a sidecar at its end is a stream that stopped (reconnecting:
  it plays again from the start).
"""

from __future__ import annotations

import argparse
import logging
import time
from collections import deque
from typing import cast

import cv2
import numpy as np
import zenoh

from drivers.camera_publish import FramePublisher
from drivers.camera_record import Recorder
from drivers.camera_source import (
    Backoff,
    FileIdentity,
    FrameSource,
    Grab,
    SourceError,
    classify,
    file_identity,
    open_source,
)
from drivers.camera_stamps import SidecarError, sidecar_path
from edge import keys
from edge.config import CameraConfig, Config
from edge.messages import Array, CameraFrame, RealTime
from edge.processes import process_name
from edge.runtime import Process, run_process

log = logging.getLogger("drivers.camera")

ENDED_POLL_S = 0.25
MAX_WAIT_SLICE_S = 0.2
REALTIME_PERIOD_S = 0.25  # RealTime reaches health this often (and whenever shedding starts or stops)
SHED_REPORT_S = 2.0  # "shedding" tells what was left out this long ago at most; then the driver is ok again


def _view(arr: np.ndarray) -> Array:
    """A uint8 array as an Array whose data is a view of the array's memory (encoded without a copy first)."""
    a = np.ascontiguousarray(arr)
    view = cast("bytes", a.data.cast("B"))  # msgspec encodes a memoryview as the bytes it shows
    return Array(dtype="uint8", shape=tuple(int(d) for d in a.shape), data=view)


def make_frame(grab: Grab, encoding: str, jpeg_quality: int, seq: int, source: str, recv_mono_ns: int) -> CameraFrame:
    """The CameraFrame of a grab: raw BGR, or JPEG at ``jpeg_quality``. The image is a view of the grab's pixels
    (or of the JPEG buffer), not a copy: encode the frame while the grab is alive."""
    h, w = grab.image.shape[:2]
    if encoding == "jpeg":
        ok, buf = cv2.imencode(".jpg", grab.image, [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality])
        if not ok:
            raise ValueError(f"JPEG encoding failed for a {w}x{h} frame")
        image = _view(buf.reshape(-1))
    else:
        image = _view(grab.image)
    return CameraFrame(
        stamp_ns=grab.stamp_ns,
        recv_mono_ns=recv_mono_ns,
        seq=seq,
        source=source,
        clock=grab.clock,
        width=w,
        height=h,
        encoding="jpeg" if encoding == "jpeg" else "bgr8",
        image=image,
        frame_index=grab.frame_index,
    )


def _paths_identity(source: str) -> tuple[FileIdentity | None, ...]:
    side = sidecar_path(source)
    return (file_identity(source), file_identity(side)) if side.exists() else (file_identity(source),)


class CameraDriver:
    """The worker of one camera process (see the module doc)."""

    def __init__(self, proc: Process, name: str, cam: CameraConfig, epoch_ns: int | None) -> None:
        self.proc = proc
        self.name = name
        self.cam = cam
        self.epoch_ns = epoch_ns
        self.kind = classify(cam.source)
        self.pub = FramePublisher(proc.require_bus(), keys.camera_frame(proc.vehicle, name))
        self.recorder: Recorder | None = None
        if cam.record is not None:
            self.recorder = Recorder(
                cam.record,
                name,
                codec=cam.record_codec,
                fps=cam.fps,
                queue_frames=cam.record_queue_frames,
                on_error=lambda kind, msg: proc.health.error(kind, msg),
            )
        self.src: FrameSource | None = None
        self.seq = 0
        self.backoff = Backoff(cam.reconnect_max_s)
        self._resume: tuple[tuple[FileIdentity | None, ...], int] | None = None  # identity, next frame
        self._ended: tuple[FileIdentity | None, ...] | None = None
        self._last_problem = ""
        self._last_problem_log = 0.0
        self._record_dropped = 0
        self._checked_size = False
        self.received = 0  # frames the source gave (read or passed over)
        self.shed = 0  # passed over to keep up
        self._shed_after_ns = round(cam.shed_after_s * 1e9)
        self._shed_recent: deque[tuple[int, int]] = deque()  # (monotonic ns, frames) of the recent sheds
        self._shedding = ""
        self._lag_s = 0.0
        self._lag_max_s = 0.0
        self._last_realtime = 0.0

    # -- states -----------------------------------------------------------------------------------------
    def _problem(self, kind: str, message: str, device: str) -> None:
        self.proc.health.error(kind, message)
        self.proc.health.set_device(device)
        self.proc.health.set_state("degraded", f"camera {self.name}: {device}: {message}")
        now = time.monotonic()
        if message != self._last_problem or now - self._last_problem_log > 30.0:
            log.warning("%s camera=%s device=%s error=%s", kind, self.name, device, message)
            self._last_problem, self._last_problem_log = message, now

    def _close(self) -> None:
        if self.src is not None:
            self.src.close()
            self.src = None
        if self._shedding:  # no source, nothing being shed (the counts stay)
            log.info("shedding over camera=%s shed=%d in all", self.name, self.shed)
            self._shedding = ""
            self._shed_recent.clear()

    def _try_open(self) -> bool:
        source = self.cam.source
        start = 0
        if self.kind == "file" and self._resume is not None and self._resume[0] == _paths_identity(source):
            start = self._resume[1]
        try:
            src = open_source(
                source, self.cam.width, self.cam.height, self.cam.fps, self.epoch_ns, self.cam.playback_clock, start
            )
        except SidecarError as exc:
            self._problem("sidecar", str(exc), "reconnecting")
            return False
        except (SourceError, cv2.error) as exc:
            self._problem("open", str(exc), "reconnecting")
            return False
        self.src, self._resume, self._ended, self._checked_size = src, None, None, False
        self.backoff.reset()
        paced = getattr(src, "paced_by", "fps" if self.kind == "file" else "device")
        log.info(
            "open camera=%s kind=%s source=%s start_frame=%d paced_by=%s", self.name, self.kind, source, start, paced
        )
        self.proc.health.set_device("open")
        self.proc.health.set_state("ok", f"camera {self.name}: {self.kind} {source} open")
        return True

    # -- loop -------------------------------------------------------------------------------------------
    def loop(self) -> None:
        try:
            while self.proc.running:
                self.proc.progress()
                if self.src is None:
                    if self._ended is not None:  # a new video file (not just a new sidecar) ends "ended"
                        video_now = file_identity(self.cam.source)
                        if video_now is None or video_now == self._ended[0]:
                            self.proc.wait(ENDED_POLL_S)
                            continue
                        log.info("camera=%s a new file is at %s", self.name, self.cam.source)
                    if not self._try_open():
                        self.proc.wait(self.backoff.next_delay())
                        continue
                self._step()
        finally:
            self._close()
            if self.recorder is not None:
                self.recorder.close(timeout=1.0)  # within the runtime's stop grace
                self._count_record_drops()
            self._set_realtime()  # the final counters (the runtime publishes them once more after the worker)
            self.pub.close()
            log.info(
                "counts camera=%s received=%d published=%d shed=%d lag_max=%.3fs",
                self.name,
                self.received,
                self.seq,
                self.shed,
                self._lag_max_s,
            )

    def _step(self) -> None:
        src = self.src
        assert src is not None
        if src.vanished():
            if src.identity is not None:
                self._resume = (src.identity, src.next_index)
            self._close()
            self._problem("source", f"{self.cam.source}: vanished or replaced", "reconnecting")
            return
        try:
            self._shed_backlog(src)
            grab = src.read()
        except (cv2.error, ValueError) as exc:
            self.proc.health.error("read", f"{self.cam.source}: {exc}")
            grab = None
        if grab is None:
            self._end_of_stream(src)
            return
        self.received += 1
        self.proc.health.input("frames")
        self._check_size(grab)
        if grab.due_mono_ns is not None and not self._wait_until(grab.due_mono_ns):
            return
        self._publish(grab)
        self._update_shedding()
        if time.monotonic() - self._last_realtime >= REALTIME_PERIOD_S:
            self._set_realtime()

    # -- load shedding ----------------------------------------------------------------------------------
    def _shed_backlog(self, src: FrameSource) -> None:
        """Behind by more than shed_after_s: pass over every frame whose successor is due too (latest wins)."""
        now = time.monotonic_ns()
        due = src.due_of(src.next_index)
        if due is None or now - due <= self._shed_after_ns:
            return
        n = 0
        while (following := src.due_of(src.next_index + 1)) is not None and following <= now and src.skip():
            n += 1
        if n == 0:
            return
        self.received += n
        self.shed += n
        self.proc.health.input("frames", n)
        self._shed_recent.append((now, n))
        recent = sum(k for _, k in self._shed_recent)
        started = not self._shedding
        self._shedding = (
            f"{(now - due) / 1e9:.2f} s behind the frame times: publishing the newest frame only, "
            f"{recent} frames left out in {SHED_REPORT_S:g} s"
        )
        self.proc.health.set_state("degraded", f"camera {self.name}: shedding: {self._shedding}")
        if started:
            log.warning("shedding camera=%s %s (shed=%d in all)", self.name, self._shedding, self.shed)
            self._set_realtime()

    def _update_shedding(self) -> None:
        """Shedding is over once nothing was left out for SHED_REPORT_S: the state is ok again."""
        if not self._shedding:
            return
        horizon = time.monotonic_ns() - round(SHED_REPORT_S * 1e9)
        while self._shed_recent and self._shed_recent[0][0] < horizon:
            self._shed_recent.popleft()
        if self._shed_recent:
            return
        log.info("shedding over camera=%s shed=%d in all", self.name, self.shed)
        self._shedding = ""
        if self.src is not None:
            self.proc.health.set_state("ok", f"camera {self.name}: {self.kind} {self.cam.source} open")
        self._set_realtime()

    def _set_realtime(self) -> None:
        self._last_realtime = time.monotonic()
        self.proc.health.set_realtime(
            RealTime(
                unit="frames",
                received=self.received,
                processed=self.received - self.shed,
                shed=self.shed,
                published=self.seq,
                lag_s=round(self._lag_s, 4),
                lag_max_s=round(self._lag_max_s, 4),
                shedding=self._shedding,
            )
        )

    def _end_of_stream(self, src: FrameSource) -> None:
        identity = src.identity
        self._close()
        self._set_realtime()  # the counters of the whole file before health says it ended
        if src.ends_for_good and identity is not None:  # sidecar playback: done until a new file
            if getattr(src, "sidecar_short", False):
                self.proc.health.error("sidecar", f"{sidecar_path(self.cam.source)}: fewer stamps than video frames")
            self._ended = identity
            self.proc.health.set_device("ended")
            self.proc.health.set_state("ok", f"camera {self.name}: {self.cam.source} played to its end")
            log.info("ended camera=%s source=%s frames=%d", self.name, self.cam.source, src.next_index)
            return
        self._problem("stream", f"{self.cam.source}: stopped giving frames", "reconnecting")
        self.proc.wait(self.backoff.next_delay())

    def _wait_until(self, due_mono_ns: int) -> bool:
        while self.proc.running:
            remaining = (due_mono_ns - time.monotonic_ns()) / 1e9
            if remaining <= 0:
                return True
            self.proc.wait(min(remaining, MAX_WAIT_SLICE_S))
            self.proc.progress()
        return False

    def _check_size(self, grab: Grab) -> None:
        if self._checked_size:
            return
        self._checked_size = True
        h, w = grab.image.shape[:2]
        if (w, h) != (self.cam.width, self.cam.height):
            msg = f"{self.cam.source}: frames are {w}x{h}, the config says {self.cam.width}x{self.cam.height}"
            self.proc.health.error("resolution", msg)
            log.warning("resolution camera=%s %s (published as they come)", self.name, msg)

    def _publish(self, grab: Grab) -> None:
        try:
            mono = time.monotonic_ns()
            frame = make_frame(grab, self.cam.encoding, self.cam.jpeg_quality, self.seq, self.proc.name, mono)
            self.pub.put(frame)
        except (ValueError, zenoh.ZError) as exc:
            self.proc.health.error("publish", str(exc))
        else:
            self.seq += 1
            self.proc.health.output("frames")
            since = grab.due_mono_ns if grab.due_mono_ns is not None else grab.grab_mono_ns
            self._lag_s = max(0.0, (time.monotonic_ns() - since) / 1e9)
            self._lag_max_s = max(self._lag_max_s, self._lag_s)
        if self.recorder is not None:
            self.recorder.offer(grab)
            self._count_record_drops()
        if self.cam.publish_delay_s > 0:  # tests only: a computer too slow for the frame rate
            self.proc.wait(self.cam.publish_delay_s)

    def _count_record_drops(self) -> None:
        assert self.recorder is not None
        dropped = self.recorder.dropped
        if dropped > self._record_dropped:
            self.proc.health.error(
                "record_dropped", f"recorder behind: {dropped} frames not recorded", n=dropped - self._record_dropped
            )
            self._record_dropped = dropped


def run(cfg: Config, name: str, args: argparse.Namespace) -> int:
    cam = cfg.camera[name]
    epoch_ns: int | None = getattr(args, "epoch_ns", None)
    if epoch_ns is None:
        epoch_ns = cam.playback_epoch_ns

    def worker(proc: Process) -> None:
        CameraDriver(proc, name, cam, epoch_ns).loop()

    return run_process(process_name("camera", name), cfg, worker, log_level=getattr(args, "log_level", "INFO"))
