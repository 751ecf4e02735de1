"""Test harness: configs on free ports, real processes started as the CLI starts them, bus helpers."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import tomli_w

from edge.bus import Bus, Received, Subscription
from edge.config import load_config, shipped_config_path
from tools.net import free_port


def make_config(
    tmp_path: Path, patch: Callable[[dict[str, Any]], None] | None = None, name: str = "vehicle.toml"
) -> Path:
    """The shipped simulated vehicle, moved to free ports and tmp_path, then ``patch``ed; returns the file."""
    raw = tomllib.loads(shipped_config_path().read_text())
    for proc in raw["bus"]["endpoints"]:
        raw["bus"]["endpoints"][proc] = f"tcp/127.0.0.1:{free_port()}"
    run_dir = tmp_path / "run"
    run_dir.mkdir(exist_ok=True)
    raw["sim"]["run_dir"] = str(run_dir)
    raw["queue"]["path"] = str(tmp_path / "queue.sqlite")
    for lidar in raw.get("lidar", {}).values():
        lidar["data_port"] = free_port(socket.SOCK_DGRAM)
        lidar["position_port"] = free_port(socket.SOCK_DGRAM)
    for cam in raw.get("camera", {}).values():
        cam["source"] = str(run_dir / "camera.avi")
    for g in raw.get("gnss", {}).values():
        g["port"] = str(run_dir / "gps")
    for c in raw.get("can", {}).values():
        c["channel"] = str(run_dir / "can")
    if patch is not None:
        patch(raw)
    path = tmp_path / name
    path.write_text(tomli_w.dumps(raw))
    load_config(path)  # a test config must itself be valid unless the test patches it not to be
    return path


def pothole_cmd(*args: str) -> list[str]:
    return [sys.executable, "-m", "edge", *args]


class Proc:
    """A real OS process running `pothole ...`; stderr goes to a file the test can read."""

    def __init__(self, args: list[str], log_path: Path, env: dict[str, str] | None = None, stdout: Any = None) -> None:
        self.log_path = log_path
        self._log = open(log_path, "wb")  # noqa: SIM115
        full_env = dict(os.environ)
        full_env.update(env or {})
        self.popen = subprocess.Popen(
            args, stdout=stdout if stdout is not None else subprocess.DEVNULL, stderr=self._log, env=full_env
        )

    @property
    def pid(self) -> int:
        return self.popen.pid

    def log(self) -> str:
        return self.log_path.read_text(errors="replace")

    def stop(self, sig: int = signal.SIGTERM, timeout: float = 5.0) -> int:
        if self.popen.poll() is None:
            self.popen.send_signal(sig)
        try:
            rc = self.popen.wait(timeout)
        except subprocess.TimeoutExpired:
            self.popen.kill()
            rc = self.popen.wait(5)
        self._log.close()
        return rc

    def __enter__(self) -> Proc:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def start(tmp_path: Path, label: str, *args: str, env: dict[str, str] | None = None, stdout: Any = None) -> Proc:
    return Proc(pothole_cmd(*args), tmp_path / f"{label}.log", env=env, stdout=stdout)


def tool_bus(config: Path) -> Bus:
    return Bus(load_config(config), None)


def collect(sub: Subscription[Any], n: int, timeout: float) -> list[Received[Any]]:
    """Up to ``n`` messages within ``timeout`` seconds."""
    out: list[Received[Any]] = []
    deadline = time.monotonic() + timeout
    while len(out) < n and time.monotonic() < deadline:
        item = sub.recv(timeout=max(0.0, min(0.2, deadline - time.monotonic())))
        if item is not None:
            out.append(item)
    return out


def wait_for(pred: Callable[[], bool], timeout: float, interval: float = 0.05) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(interval)
    return pred()
