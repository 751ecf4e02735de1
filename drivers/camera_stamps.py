"""The frame-stamp sidecar of a camera video: ``<video stem>.stamps.csv`` beside the video.

Format (version 1, UTF-8 text, one row per video frame, in frame order)::

    # pothole-edge camera stamps v1; time=relative; clock=device
    frame,stamp_ns
    0,0
    1,33366667

- Lines starting with ``#`` before the header are comments; ``key=value`` pairs in them set metadata:
  ``time`` is ``relative`` (default: device nanoseconds from any origin, e.g. the simulator's drive start)
  or ``absolute`` (UTC nanoseconds), ``clock`` is where absolute stamps came from (gnss, pps, device, host;
  default device). Unknown keys are ignored.
- The header is exactly ``frame,stamp_ns``. ``frame`` counts from 0 without gaps (row k is video frame k);
  ``stamp_ns`` is an integer that strictly increases.

A file without comment lines (``frame,stamp_ns`` then rows) is a relative, device-clock sidecar: that is
what the simulator writes. The recorder writes absolute stamps with the clock of the frames it recorded.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Literal, get_args

import numpy as np

from edge.messages import Clock

HEADER = "frame,stamp_ns"
SUFFIX = ".stamps.csv"
TimeBase = Literal["relative", "absolute"]
_PAIR = re.compile(r"([A-Za-z_]+)=([A-Za-z0-9_.-]+)")


class SidecarError(ValueError):
    """A sidecar that cannot be used; the message names the file and the line."""


@dataclass(frozen=True)
class Sidecar:
    """Stamps of frames 0..n-1 (int64 ns) and how to read them."""

    path: Path
    stamps_ns: np.ndarray
    time: TimeBase = "relative"
    clock: Clock = "device"

    def __len__(self) -> int:
        return int(self.stamps_ns.size)


def sidecar_path(video: str | Path) -> Path:
    """``camera.avi`` -> ``camera.stamps.csv`` (same folder, the video's suffix replaced)."""
    p = Path(video)
    return p.with_name(p.stem + SUFFIX)


def read_sidecar(path: str | Path) -> Sidecar:
    """Parse a sidecar; raises :class:`SidecarError` naming the file, line and reason."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise SidecarError(f"{p}: cannot read: {exc}") from exc
    meta: dict[str, str] = {}
    stamps: list[int] = []
    header_seen = False
    for lineno, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if not line:
            continue
        if not header_seen:
            if line.startswith("#"):
                meta.update(dict(_PAIR.findall(line)))
                continue
            if line.replace(" ", "") != HEADER:
                raise SidecarError(f"{p}:{lineno}: expected the header {HEADER!r}, got {line[:60]!r}")
            header_seen = True
            continue
        parts = line.split(",")
        if len(parts) != 2:
            raise SidecarError(f"{p}:{lineno}: expected 2 fields 'frame,stamp_ns', got {len(parts)}")
        try:
            frame, stamp = int(parts[0]), int(parts[1])
        except ValueError as exc:
            raise SidecarError(f"{p}:{lineno}: not integers: {line[:60]!r}") from exc
        if frame != len(stamps):
            raise SidecarError(f"{p}:{lineno}: frame {frame} where frame {len(stamps)} was expected (no gaps)")
        if stamps and stamp <= stamps[-1]:
            raise SidecarError(f"{p}:{lineno}: stamp_ns {stamp} does not increase (previous {stamps[-1]})")
        stamps.append(stamp)
    if not header_seen:
        raise SidecarError(f"{p}: no header {HEADER!r}")
    time_base = meta.get("time", "relative")
    if time_base not in get_args(TimeBase):
        raise SidecarError(f"{p}: time={time_base!r} is not one of relative, absolute")
    clock = meta.get("clock", "device")
    if clock not in get_args(Clock):
        raise SidecarError(f"{p}: clock={clock!r} is not one of {', '.join(get_args(Clock))}")
    return Sidecar(p, np.asarray(stamps, dtype=np.int64), time_base, clock)  # type: ignore[arg-type]


class SidecarWriter:
    """Writes a sidecar row by row (each row flushed to the OS, so a crash keeps the rows written)."""

    def __init__(self, path: str | Path, time: TimeBase = "absolute", clock: Clock = "host") -> None:
        self.path = Path(path)
        self._f: IO[str] = open(self.path, "w", encoding="utf-8", newline="\n")  # noqa: SIM115
        self._f.write(f"# pothole-edge camera stamps v1; time={time}; clock={clock}\n{HEADER}\n")
        self.rows = 0
        self._last: int | None = None

    def write(self, stamp_ns: int) -> None:
        """The stamp of the next frame (frame numbers are implicit: 0, 1, 2 ...)."""
        if self._last is not None and stamp_ns <= self._last:
            stamp_ns = self._last + 1  # keep the file valid when the host clock steps back
        self._f.write(f"{self.rows},{stamp_ns}\n")
        self._f.flush()
        self._last = stamp_ns
        self.rows += 1

    def close(self) -> None:
        self._f.close()


@dataclass(frozen=True)
class Rebased:
    """A sidecar's stamps as UTC ns, the clock they are said to come from and the epoch used (or None)."""

    stamps_ns: np.ndarray
    clock: Clock
    epoch_ns: int | None


def rebase(sidecar: Sidecar, epoch_ns: int | None, epoch_clock: Clock, wall_now_ns: int) -> Rebased:
    """The published stamps of a sidecar's frames.

    - epoch given, relative sidecar: ``epoch + stamp_k`` (the first frame is epoch + its own offset);
    - epoch given, absolute sidecar: ``epoch + (stamp_k - stamp_0)``; either way the clock is ``epoch_clock``;
    - no epoch, relative: placed at the host wall time of opening (``now + stamp_k - stamp_0``), clock device;
    - no epoch, absolute: the stamps as written, with the sidecar's clock (a recording replays as recorded).
    """
    s = sidecar.stamps_ns
    first = int(s[0]) if s.size else 0
    if epoch_ns is not None:
        offset = epoch_ns if sidecar.time == "relative" else epoch_ns - first
        return Rebased(s + offset, epoch_clock, epoch_ns)
    if sidecar.time == "relative":
        return Rebased(s + (wall_now_ns - first), "device", None)
    return Rebased(s.copy(), sidecar.clock, None)
