"""Recording camera frames: AVI segments (MJPG or lossless FFV1) each with its stamp sidecar.

The live path only calls :meth:`Recorder.offer`, which never blocks: frames go into a bounded queue that a
writer thread empties; when the queue is full the frame is not recorded and counted in ``dropped``.
Segments are named ``<camera>-<UTC start>-<n>.avi`` with ``<same>.stamps.csv`` beside them (absolute
stamps, the frames' clock), so a segment replays through the camera driver as a file source with the stamps
it was recorded with. A segment closes when it reaches ``record.max_bytes`` (measured on disk, where
FFmpeg's writer arrives in 256 KiB blocks, so a segment may overshoot by that much) or the frame size changes;
beyond ``record.max_files`` segments the oldest are deleted.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections.abc import Callable
from pathlib import Path

import cv2

from drivers.camera_source import Grab
from drivers.camera_stamps import SidecarWriter, sidecar_path
from edge.config.schema import Record

log = logging.getLogger("drivers.camera.record")

ErrorSink = Callable[[str, str], None]


class _Segment:
    def __init__(self, path: Path, codec: str, fps: float, size: tuple[int, int], clock: str) -> None:
        self.path = path
        self.size = size
        self.writer = cv2.VideoWriter(str(path), cv2.CAP_FFMPEG, cv2.VideoWriter.fourcc(*codec), fps, size)
        if not self.writer.isOpened():
            raise OSError(f"cannot open a {codec} video writer at {path}")
        self.stamps = SidecarWriter(sidecar_path(path), time="absolute", clock=clock)  # type: ignore[arg-type]
        self.frames = 0

    def write(self, grab: Grab) -> None:
        self.writer.write(grab.image)
        self.stamps.write(grab.stamp_ns)
        self.frames += 1

    def bytes(self) -> int:
        try:
            return self.path.stat().st_size
        except OSError:
            return 0

    def close(self) -> None:
        self.writer.release()
        self.stamps.close()


class Recorder:
    """Writes offered frames in a background thread; see the module doc."""

    def __init__(
        self,
        rec: Record,
        camera: str,
        *,
        codec: str = "MJPG",
        fps: float = 30.0,
        queue_frames: int = 8,
        on_error: ErrorSink | None = None,
    ) -> None:
        self.dir = Path(rec.dir)
        self.max_bytes = rec.max_bytes
        self.max_files = rec.max_files
        self.camera = camera
        self.codec = codec
        self.fps = fps
        self.on_error = on_error or (lambda kind, msg: None)
        self.dropped = 0
        self.written = 0
        self.segments: list[Path] = []
        self._q: queue.Queue[Grab | None] = queue.Queue(maxsize=max(1, queue_frames))
        self._seg: _Segment | None = None
        self._n = 0
        self._last_fail = 0.0
        self._thread = threading.Thread(target=self._run, name=f"record-{camera}", daemon=True)
        self._thread.start()

    def offer(self, grab: Grab) -> bool:
        """Queue a frame for recording; False (and counted) when the recorder is behind. Never blocks."""
        try:
            self._q.put_nowait(grab)
            return True
        except queue.Full:
            self.dropped += 1
            return False

    def close(self, timeout: float = 2.0) -> None:
        """Write what is queued (up to ``timeout``), close the segment."""
        deadline = time.monotonic() + timeout
        while self._thread.is_alive():
            try:
                self._q.put(None, timeout=0.1)
                break
            except queue.Full:
                if time.monotonic() > deadline:
                    break
        self._thread.join(max(0.0, deadline - time.monotonic()))

    def _run(self) -> None:
        while True:
            grab = self._q.get()
            if grab is None:
                break
            try:
                self._write(grab)
            except (OSError, cv2.error) as exc:
                self.dropped += 1
                self._close_segment()
                now = time.monotonic()
                if now - self._last_fail > 5.0:  # one log line per 5 s, every failure counted
                    log.warning("recording failed dir=%s error=%s", self.dir, exc)
                    self._last_fail = now
                self.on_error("record", f"{self.dir}: {exc}")
        self._close_segment()

    def _write(self, grab: Grab) -> None:
        h, w = grab.image.shape[:2]
        seg = self._seg
        if seg is not None and (seg.size != (w, h) or seg.bytes() >= self.max_bytes):
            self._close_segment()
            seg = None
        if seg is None:
            seg = self._open_segment((w, h), grab.clock)
        seg.write(grab)
        self.written += 1

    def _open_segment(self, size: tuple[int, int], clock: str) -> _Segment:
        self.dir.mkdir(parents=True, exist_ok=True)
        stamp = time.strftime("%Y%m%dT%H%M%S", time.gmtime())
        self._n += 1
        path = self.dir / f"{self.camera}-{stamp}-{self._n:04d}.avi"
        self._seg = _Segment(path, self.codec, self.fps, size, clock)
        self.segments.append(path)
        log.info("recording segment=%s codec=%s size=%dx%d", path, self.codec, *size)
        self._prune()
        return self._seg

    def _close_segment(self) -> None:
        if self._seg is not None:
            self._seg.close()
            self._seg = None

    def _prune(self) -> None:
        videos = sorted(self.dir.glob(f"{self.camera}-*.avi"))
        for old in videos[: max(0, len(videos) - self.max_files)]:
            for p in (old, sidecar_path(old)):
                p.unlink(missing_ok=True)
            log.info("recording deleted segment=%s (over max_files=%d)", old, self.max_files)
