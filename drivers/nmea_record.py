"""Raw recording of what the GPS driver read: the bytes exactly, in files `replay nmea` plays back.

Files are ``<dir>/gps-<name>-<UTC yyyymmddThhmmss>.nmea``; a new one starts when the current one reaches
``max_bytes`` (at a read boundary), and the oldest are deleted beyond ``max_files``.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import BinaryIO

from edge.config.schema import Record

log = logging.getLogger("drivers.gps.record")


class RawRecorder:
    def __init__(self, cfg: Record, name: str) -> None:
        self.dir = Path(cfg.dir)
        self.max_bytes = cfg.max_bytes
        self.max_files = cfg.max_files
        self.name = name
        self._file: BinaryIO | None = None
        self._size = 0
        self._serial = 0
        self.errors = 0

    def write(self, data: bytes) -> None:
        try:
            if self._file is None or self._size >= self.max_bytes:
                self._rotate()
            assert self._file is not None
            self._file.write(data)
            self._file.flush()
            self._size += len(data)
        except OSError as exc:
            self.errors += 1
            log.warning("recording failed dir=%s error=%s", self.dir, exc)
            self._file = None

    def _rotate(self) -> None:
        self.close()
        self.dir.mkdir(parents=True, exist_ok=True)
        stamp = time.strftime("%Y%m%dT%H%M%S", time.gmtime())
        self._serial += 1
        path = self.dir / f"gps-{self.name}-{stamp}-{self._serial:04d}.nmea"
        self._file = open(path, "ab")  # noqa: SIM115
        self._size = 0
        files = sorted(self.dir.glob(f"gps-{self.name}-*.nmea"))
        for old in files[: max(0, len(files) - self.max_files)]:
            old.unlink(missing_ok=True)

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
        self._file = None
