"""The systemd notify protocol on a real unix datagram socket: READY, watchdog pings, STOPPING, exit 0."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

from harness import make_config

PEER = str(Path(__file__).parent / "procs" / "peer.py")


class NotifySocket:
    def __init__(self, path: Path) -> None:
        self.path = path
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(str(path))
        self.sock.settimeout(0.1)
        self.log: list[tuple[float, str]] = []

    def read_until(self, pred: str, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            try:
                data = self.sock.recv(4096).decode()
            except TimeoutError:
                continue
            for field in data.split("\n"):
                self.log.append((time.monotonic(), field))
                if field == pred:
                    return True
        return False

    def count(self, field: str, since: float = 0.0) -> int:
        return sum(1 for t, f in self.log if f == field and t >= since)


def start(cfg: Path, ns: NotifySocket, log: Path, *extra: str) -> subprocess.Popen[bytes]:
    env = dict(os.environ, NOTIFY_SOCKET=str(ns.path), WATCHDOG_USEC="200000")
    return subprocess.Popen(
        [sys.executable, PEER, str(cfg), "driver-gps-main", "idle", *extra],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=open(log, "w"),
    )


def test_ready_watchdog_stopping_and_clean_exit(tmp_path: Path) -> None:
    cfg = make_config(tmp_path)
    ns = NotifySocket(tmp_path / "notify.sock")
    p = start(cfg, ns, tmp_path / "p.log")
    try:
        assert ns.read_until("READY=1", 20), ns.log
        t_ready = time.monotonic()
        ns.read_until("never", 1.0)
        pings = ns.count("WATCHDOG=1", t_ready)
        assert pings >= 10, f"only {pings} watchdog pings in 1 s with WATCHDOG_USEC=200000"
        first_ping = next(i for i, (_, f) in enumerate(ns.log) if f == "WATCHDOG=1")
        ready = next(i for i, (_, f) in enumerate(ns.log) if f == "READY=1")
        assert ready < first_ping
        t_term = time.monotonic()
        p.send_signal(signal.SIGTERM)
        assert ns.read_until("STOPPING=1", 2.0), ns.log[-5:]
        assert p.wait(5) == 0
        assert time.monotonic() - t_term < 2.0, "did not stop within 2 s"
    finally:
        if p.poll() is None:
            p.kill()


def test_stuck_worker_stops_pinging(tmp_path: Path) -> None:
    cfg = make_config(tmp_path)
    ns = NotifySocket(tmp_path / "notify.sock")
    p = start(cfg, ns, tmp_path / "p.log", "--hang-after", "0.5")
    try:
        assert ns.read_until("READY=1", 20)
        ns.read_until("never", 1.5)  # the worker hangs 0.5 s after start
        t = time.monotonic()
        ns.read_until("never", 1.0)
        assert ns.count("WATCHDOG=1") > 0, "never pinged before hanging"
        assert ns.count("WATCHDOG=1", since=t) == 0, "a stuck worker kept the watchdog fed"
    finally:
        p.kill()
        p.wait(5)
