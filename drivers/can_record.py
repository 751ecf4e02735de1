"""Rotating candump recording of every received frame (python-can's CanutilsLogWriter, the `.log` format that
`pothole replay can` and `can.LogReader` read back).

Files are ``<dir>/can-<name>-<UTC time>.log``; a new one starts when the current one reaches max_bytes, and
the oldest are deleted beyond max_files. Buffers are flushed at least every ``flush_s`` seconds.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

import can

from edge.config.schema import Record

log = logging.getLogger("drivers.can.record")


class CandumpRecorder:
    def __init__(self, cfg: Record, name: str, channel: str, flush_s: float = 1.0) -> None:
        self.dir = Path(cfg.dir)
        self.max_bytes = cfg.max_bytes
        self.max_files = cfg.max_files
        self.name = name
        self.channel = channel
        self.flush_s = flush_s
        self.frames = 0
        self._writer: can.CanutilsLogWriter | None = None
        self._path: Path | None = None
        self._last_flush = time.monotonic()
        self.dir.mkdir(parents=True, exist_ok=True)

    @property
    def path(self) -> Path | None:
        """The file being written now."""
        return self._path

    def files(self) -> list[Path]:
        return sorted(self.dir.glob(f"can-{self.name}-*.log"))

    def _open(self) -> can.CanutilsLogWriter:
        now_ns = time.time_ns()  # one reading for both parts: names sort in the order the files were opened
        stamp = time.strftime("%Y%m%dT%H%M%S", time.gmtime(now_ns // 1_000_000_000))
        path = self.dir / f"can-{self.name}-{stamp}-{now_ns % 1_000_000_000:09d}.log"
        self._path = path
        self._writer = can.CanutilsLogWriter(path, channel=self.channel)
        log.info("recording to %s", path)
        self._prune()
        return self._writer

    def _prune(self) -> None:
        files = self.files()
        for old in files[: max(0, len(files) - self.max_files)]:
            try:
                old.unlink()
                log.info("recording deleted oldest file %s", old)
            except OSError as exc:
                log.warning("cannot delete old recording %s: %s", old, exc)

    def write(self, msg: can.Message) -> None:
        writer = self._writer or self._open()
        writer.on_message_received(msg)
        self.frames += 1
        now = time.monotonic()
        if now - self._last_flush >= self.flush_s:
            writer.file.flush()
            self._last_flush = now
        if writer.file.tell() >= self.max_bytes:
            writer.stop()
            self._writer = None

    def close(self) -> None:
        if self._writer is not None:
            self._writer.stop()
            self._writer = None
