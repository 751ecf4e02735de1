"""A small launcher for development and the demo: each process its own child, stopped together.

Production uses systemd (see systemd/ and docs/RUNBOOK.md). Children never inherit stdout (which carries
the parent's data); their stderr goes to one log file each.
"""

from __future__ import annotations

import logging
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

log = logging.getLogger("edge.launcher")


@dataclass
class Child:
    name: str
    argv: list[str]
    log_path: Path
    popen: subprocess.Popen[bytes]
    log_file: IO[bytes]


@dataclass
class Launcher:
    """Starts `pothole ...` children and stops them all (SIGTERM, then SIGKILL after a grace period)."""

    log_dir: Path
    config: str | None = None
    children: list[Child] = field(default_factory=list)

    def start(self, name: str, *args: str) -> Child:
        argv = [sys.executable, "-m", "edge", *args]
        if self.config:
            argv += ["--config", self.config]
        self.log_dir.mkdir(parents=True, exist_ok=True)
        log_path = self.log_dir / f"{name}.log"
        log_file = open(log_path, "ab")  # noqa: SIM115 - closed in stop_all
        popen = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=log_file)
        child = Child(name, argv, log_path, popen, log_file)
        self.children.append(child)
        log.info("started %s pid=%d log=%s", name, popen.pid, log_path)
        return child

    def dead(self) -> list[Child]:
        return [c for c in self.children if c.popen.poll() is not None]

    def stop_all(self, grace_s: float = 3.0) -> dict[str, int]:
        for c in self.children:
            if c.popen.poll() is None:
                c.popen.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + grace_s
        codes: dict[str, int] = {}
        for c in self.children:
            try:
                codes[c.name] = c.popen.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                log.warning("%s did not stop within %.1f s: killing", c.name, grace_s)
                c.popen.kill()
                codes[c.name] = c.popen.wait(5)
            c.log_file.close()
        self.children.clear()
        return codes

    def __enter__(self) -> Launcher:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop_all()
