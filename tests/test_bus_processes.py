"""Real OS processes exchanging typed messages over Zenoh on loopback; liveliness after SIGKILL."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
from harness import make_config, tool_bus, wait_for

from edge import keys
from edge.bus import Subscription
from edge.messages import Health

PEER = str(Path(__file__).parent / "procs" / "peer.py")


def peer(cfg: Path, name: str, role: str, log: Path, *extra: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, PEER, str(cfg), name, role, *extra],
        stdout=subprocess.PIPE if role == "sub" else subprocess.DEVNULL,
        stderr=open(log, "w"),
        text=True,
    )


@pytest.mark.parametrize("shm", [False, True], ids=["shm-off", "shm-on"])
def test_two_processes_exchange_typed_messages_and_a_6mb_frame(tmp_path: Path, shm: bool) -> None:
    def patch(t: dict[str, Any]) -> None:
        t["bus"]["shared_memory"] = shm

    cfg = make_config(tmp_path, patch)
    sub = peer(cfg, "driver-gps-main", "sub", tmp_path / "sub.log")
    pub = peer(cfg, "driver-can-vehicle", "pub", tmp_path / "pub.log", "--frame-bytes", str(6 * 1024 * 1024))
    rows: list[dict[str, Any]] = []
    assert sub.stdout is not None
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        line = sub.stdout.readline()
        if not line:
            break
        rows.append(json.loads(line))
        frames = [r for r in rows if r["type"] == "CameraFrame"]
        speeds = [r for r in rows if r["type"] == "VehicleSpeed"]
        if len(frames) >= 5 and len(speeds) >= 20:
            break
    pub.send_signal(signal.SIGTERM)
    sub.send_signal(signal.SIGTERM)
    assert pub.wait(5) == 0, (tmp_path / "pub.log").read_text()
    assert sub.wait(5) == 0, (tmp_path / "sub.log").read_text()
    frames = [r for r in rows if r["type"] == "CameraFrame"]
    speeds = [r for r in rows if r["type"] == "VehicleSpeed"]
    assert len(frames) >= 5 and len(speeds) >= 20, rows[-5:]
    for f in frames:
        assert f["nbytes"] == (6 * 1024 * 1024 // 1920) * 1920  # the whole image arrived
        assert f["uniform"] and f["value"] == f["seq"] % 256  # and it is the image that was sent
    # reliable speeds: consecutive, none lost, values as sent
    seqs = [r["seq"] for r in speeds]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))
    assert all(r["speed"] == r["seq"] * 0.5 for r in speeds)
    if shm:
        assert "shared_memory=True" in (tmp_path / "pub.log").read_text()


def test_sigkilled_process_leaves_liveliness_within_2s(tmp_path: Path) -> None:
    cfg = make_config(tmp_path)
    p = peer(cfg, "driver-gps-main", "idle", tmp_path / "idle.log")
    bus = tool_bus(cfg)
    token = keys.liveliness("sim-001", "driver-gps-main")
    try:
        assert wait_for(lambda: token in bus.alive(keys.all_liveliness("sim-001")), 20), "never became alive"
        p.send_signal(signal.SIGKILL)
        p.wait(5)
        t0 = time.monotonic()
        gone = wait_for(lambda: token not in bus.alive(keys.all_liveliness("sim-001"), timeout=0.3), 5, 0.05)
        elapsed = time.monotonic() - t0
        assert gone and elapsed < 2.0, f"still alive {elapsed:.2f} s after SIGKILL"
    finally:
        bus.close()


def test_the_last_health_message_carries_the_counters_set_after_the_worker_stopped(tmp_path: Path) -> None:
    cfg = make_config(tmp_path)
    got: list[Health] = []

    def counted(sub: Subscription[Health]) -> bool:
        got.extend(r.msg for r in sub.drain())
        return any(h.realtime is not None and h.realtime.published > 5 for h in got)

    with tool_bus(cfg) as bus:
        health = bus.subscribe(keys.health("sim-001", "driver-can-vehicle"), Health)
        pub = peer(cfg, "driver-can-vehicle", "pub", tmp_path / "pub.log")
        assert wait_for(lambda: counted(health), 30), (tmp_path / "pub.log").read_text()
        pub.send_signal(signal.SIGTERM)
        assert pub.wait(10) == 0, (tmp_path / "pub.log").read_text()
        time.sleep(0.5)
        counted(health)
    last = got[-1]
    assert last.state == "stopping"
    assert last.realtime is not None and last.realtime.shedding == "final" and last.realtime.unit == "speeds"
    running = [h.realtime.published for h in got if h.realtime is not None and h.realtime.shedding != "final"]
    assert running and last.realtime.published >= max(running)  # counts only grow
