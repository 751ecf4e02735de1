"""Opening and reading camera sources with OpenCV, and the backoff between attempts.

A source string (``camera.<name>.source``) is one of:

- a V4L2 device: an index (``"0"``) or a path (``/dev/video0``, ``/dev/v4l/by-id/...``);
- a GStreamer pipeline: ``"gst:v4l2src ! videoconvert ! appsink"`` (needs an OpenCV built with GStreamer);
- a stream URL: ``rtsp://``, ``rtsps://``, ``http://``, ``https://``, ``udp://``, ``tcp://``, ``rtmp://``;
- anything else is a video file path. A file with a stamp sidecar (:mod:`drivers.camera_stamps`) is played
  back as the sidecar says (:class:`PlaybackSource`); without one it is read like a live stream paced at the
  configured FPS (:class:`CaptureSource`).

Readers return a :class:`Grab` (BGR image, frame index, stamp, clock, the monotonic time it is due) or None
when the stream ended or stopped; ``due_of(k)`` says when frame k is due (paced sources) and ``skip()`` passes
over a frame without retrieving it (the driver's load shedding). File sources also notice when their path
vanishes or is replaced.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import cv2
import numpy as np

from drivers.camera_stamps import Rebased, SidecarError, read_sidecar, rebase, sidecar_path
from edge.messages import Clock

SourceKind = Literal["device", "gstreamer", "url", "file"]
URL_SCHEMES = ("rtsp://", "rtsps://", "http://", "https://", "udp://", "tcp://", "rtmp://")
STREAM_TIMEOUT_MS = 3000  # open and read timeouts of network streams (FFmpeg)
IDENTITY_CHECK_S = 0.25  # how often a file source checks that its path still holds the same file
EPOCH_CATCH_UP_S = 2.0  # an epoch at most this far in the past is caught up with; older ones pace from open


class SourceError(Exception):
    """A source that cannot be opened (the message names the source and the reason)."""


def classify(source: str) -> SourceKind:
    s = source.strip()
    if s.isdigit() or s.startswith(("/dev/video", "/dev/v4l/")):
        return "device"
    if s.startswith("gst:"):
        return "gstreamer"
    if s.lower().startswith(URL_SCHEMES):
        return "url"
    return "file"


def has_gstreamer() -> bool:
    for line in cv2.getBuildInformation().splitlines():
        if line.strip().startswith("GStreamer:"):
            return "YES" in line
    return False


FileIdentity = tuple[int, int, int, int]


def file_identity(path: str | Path) -> FileIdentity | None:
    """(device, inode, size, mtime) of a file, or None when it is absent: a changed value is another file."""
    try:
        st = os.stat(path)
    except OSError:
        return None
    return (st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns)


class Backoff:
    """Exponential delays between reconnect attempts: initial, doubling, capped at maximum."""

    def __init__(self, maximum_s: float, initial_s: float = 0.1) -> None:
        self.initial_s = min(initial_s, maximum_s)
        self.maximum_s = maximum_s
        self._next = self.initial_s
        self.attempts = 0

    def next_delay(self) -> float:
        delay = self._next
        self._next = min(self._next * 2, self.maximum_s)
        self.attempts += 1
        return delay

    def reset(self) -> None:
        self._next = self.initial_s
        self.attempts = 0


@dataclass
class Grab:
    """One frame as read: BGR (H, W, 3) uint8, its index in the source since opening, its stamp and clock,
    the host monotonic ns at grab, and when it is due for release (None: at once)."""

    image: np.ndarray
    frame_index: int
    stamp_ns: int
    clock: Clock
    grab_mono_ns: int
    due_mono_ns: int | None = None


def to_bgr(image: np.ndarray) -> np.ndarray:
    """Gray, BGRA or 16-bit frames as 8-bit BGR; raises ValueError for anything else."""
    img = image
    if img.dtype == np.uint16:
        img = (img >> 8).astype(np.uint8)
    if img.dtype != np.uint8:
        raise ValueError(f"unsupported frame dtype {img.dtype}")
    if img.ndim == 2 or (img.ndim == 3 and img.shape[2] == 1):
        return cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
    if img.ndim == 3 and img.shape[2] == 4:
        return cv2.cvtColor(img, cv2.COLOR_BGRA2BGR)
    if img.ndim == 3 and img.shape[2] == 3:
        return img
    raise ValueError(f"unsupported frame shape {img.shape}")


def open_capture(source: str, kind: SourceKind, width: int, height: int, fps: float) -> cv2.VideoCapture:
    """An opened VideoCapture for ``source``; raises :class:`SourceError` saying why not."""
    s = source.strip()
    if kind == "device":
        target: int | str = int(s) if s.isdigit() else s
        if isinstance(target, str) and not os.path.exists(target):
            raise SourceError(f"camera device {s}: not present")
        cap = cv2.VideoCapture(target, cv2.CAP_V4L2)
        if cap.isOpened():
            cap.set(cv2.CAP_PROP_FRAME_WIDTH, width)
            cap.set(cv2.CAP_PROP_FRAME_HEIGHT, height)
            cap.set(cv2.CAP_PROP_FPS, fps)
            cap.set(cv2.CAP_PROP_BUFFERSIZE, 1)  # the newest frame, not a backlog
    elif kind == "gstreamer":
        if not has_gstreamer():
            raise SourceError(f"camera source {s!r}: this OpenCV is built without GStreamer")
        cap = cv2.VideoCapture(s[len("gst:") :].strip(), cv2.CAP_GSTREAMER)
    elif kind == "url":
        params = [cv2.CAP_PROP_OPEN_TIMEOUT_MSEC, STREAM_TIMEOUT_MS, cv2.CAP_PROP_READ_TIMEOUT_MSEC, STREAM_TIMEOUT_MS]
        cap = cv2.VideoCapture(s, cv2.CAP_FFMPEG, params)
    else:
        if not os.path.isfile(s):
            raise SourceError(f"camera file {s}: not present")
        cap = cv2.VideoCapture(s, cv2.CAP_FFMPEG)
    if not cap.isOpened():
        cap.release()
        raise SourceError(f"camera {kind} {s}: OpenCV cannot open it")
    return cap


class _FileWatch:
    """Notices that a file source's path no longer holds the file that was opened."""

    def __init__(self, paths: list[Path]) -> None:
        self.paths = paths
        self.identity = tuple(file_identity(p) for p in paths)
        self._checked = time.monotonic()

    def changed(self) -> bool:
        now = time.monotonic()
        if now - self._checked < IDENTITY_CHECK_S:
            return False
        self._checked = now
        return tuple(file_identity(p) for p in self.paths) != self.identity


class CaptureSource:
    """A device, pipeline, stream or sidecar-less file: stamps are host wall time at grab (clock host)."""

    ends_for_good = False

    def __init__(self, source: str, kind: SourceKind, width: int, height: int, fps: float, start_frame: int = 0):
        self.source = source
        self.kind = kind
        self.fps = fps
        self.cap = open_capture(source, kind, width, height, fps)
        self.watch = _FileWatch([Path(source)]) if kind == "file" else None
        self.identity = self.watch.identity if self.watch else None
        self.next_index = 0
        _skip(self.cap, start_frame)
        self.next_index = start_frame
        self._anchor_mono = time.monotonic_ns()
        self._anchor_index = start_frame

    def read(self) -> Grab | None:
        if not self.cap.grab():
            return None
        wall, mono = time.time_ns(), time.monotonic_ns()
        ok, img = self.cap.retrieve()
        if not ok or img is None:
            return None
        due = None
        if self.kind == "file":  # a file is paced like the camera it stands for
            due = self._anchor_mono + round((self.next_index - self._anchor_index) * 1e9 / self.fps)
        grab = Grab(to_bgr(img), self.next_index, wall, "host", mono, due)
        self.next_index += 1
        return grab

    def due_of(self, index: int) -> int | None:
        """When frame ``index`` is due (host monotonic ns): files are paced at ``fps``; live sources: None."""
        if self.kind != "file":
            return None
        return self._anchor_mono + round((index - self._anchor_index) * 1e9 / self.fps)

    def skip(self) -> bool:
        """Pass over the next frame without retrieving it (no colour conversion, no copy); False at the end."""
        if not self.cap.grab():
            return False
        self.next_index += 1
        return True

    def vanished(self) -> bool:
        return self.watch is not None and self.watch.changed()

    def close(self) -> None:
        self.cap.release()


class PlaybackSource:
    """A video file played back by its stamp sidecar: stamps rebased (see :func:`rebase`), paced by them.

    Pacing: with an epoch at most :data:`EPOCH_CATCH_UP_S` in the past (or in the future), frame k is due at
    host wall time stamp_k (late frames go at once; the driver sheds those more than ``shed_after_s`` late);
    otherwise frame k is due (stamp_k - stamp_first) after opening.
    """

    ends_for_good = True

    def __init__(self, path: str, epoch_ns: int | None, epoch_clock: Clock, start_frame: int = 0) -> None:
        self.source = path
        self.sidecar = read_sidecar(sidecar_path(path))  # SidecarError is a ValueError the driver counts
        if len(self.sidecar) == 0:
            raise SidecarError(f"{self.sidecar.path}: no frames")
        self.cap = open_capture(path, "file", 0, 0, 0.0)
        self.watch = _FileWatch([Path(path), self.sidecar.path])
        self.identity = self.watch.identity
        wall, mono = time.time_ns(), time.monotonic_ns()
        self.rebased: Rebased = rebase(self.sidecar, epoch_ns, epoch_clock, wall)
        self.start_frame = min(start_frame, len(self.sidecar) - 1)
        _skip(self.cap, self.start_frame)
        stamps = self.rebased.stamps_ns
        first = int(stamps[self.start_frame])
        lag_s = (wall - first) / 1e9
        if epoch_ns is not None and epoch_clock != "device" and lag_s <= EPOCH_CATCH_UP_S:
            self._due_offset = mono - wall  # due_mono = stamp + (mono - wall)
            self.paced_by = "epoch"
        else:
            self._due_offset = mono - first
            self.paced_by = "open"
        self.next_index = self.start_frame
        self.sidecar_short = False

    def read(self) -> Grab | None:
        if self.next_index >= len(self.sidecar):
            self.sidecar_short = self.cap.grab()  # more video than stamps: ends at the last stamped frame
            return None
        ok, img = self.cap.read()
        if not ok or img is None:
            return None
        stamp = int(self.rebased.stamps_ns[self.next_index])
        grab = Grab(to_bgr(img), self.next_index, stamp, self.rebased.clock, time.monotonic_ns())
        grab.due_mono_ns = stamp + self._due_offset
        self.next_index += 1
        return grab

    def due_of(self, index: int) -> int | None:
        """When frame ``index`` is due (host monotonic ns); None past the last stamp."""
        if index >= len(self.sidecar):
            return None
        return int(self.rebased.stamps_ns[index]) + self._due_offset

    def skip(self) -> bool:
        """Pass over the next frame without retrieving it (no colour conversion, no copy); False at the end."""
        if self.next_index >= len(self.sidecar) or not self.cap.grab():
            return False
        self.next_index += 1
        return True

    def vanished(self) -> bool:
        return self.watch.changed()

    def close(self) -> None:
        self.cap.release()


def _skip(cap: cv2.VideoCapture, frames: int) -> None:
    """Advance past ``frames`` frames (resuming a file where it was left)."""
    for _ in range(frames):
        if not cap.grab():
            return


FrameSource = CaptureSource | PlaybackSource


def open_source(
    source: str, width: int, height: int, fps: float, epoch_ns: int | None, epoch_clock: Clock, start_frame: int = 0
) -> FrameSource:
    """The reader for ``source``: raises :class:`SourceError`, or SidecarError for a bad sidecar."""
    kind = classify(source)
    if kind == "file" and sidecar_path(source).exists():
        return PlaybackSource(source, epoch_ns, epoch_clock, start_frame)
    return CaptureSource(source, kind, width, height, fps, start_frame)
