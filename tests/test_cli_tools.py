"""`pothole echo`, `pothole health` and `pothole bench --json` against processes the test starts."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
from harness import make_config, pothole_cmd

PEER = str(Path(__file__).parent / "procs" / "peer.py")


def _publisher(cfg: Path, log: Path) -> subprocess.Popen[bytes]:
    return subprocess.Popen(
        [sys.executable, PEER, str(cfg), "driver-can-vehicle", "pub", "--frame-bytes", "192000"],
        stdout=subprocess.DEVNULL,
        stderr=open(log, "w"),
    )


def test_echo_health_against_a_running_process(tmp_path: Path) -> None:
    cfg = make_config(tmp_path)
    pub = _publisher(cfg, tmp_path / "pub.log")
    try:
        r = subprocess.run(
            pothole_cmd("echo", "vehicle/test/speed", "--count", "5", "--timeout", "30", "--config", str(cfg)),
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert r.returncode == 0, r.stderr
        lines = [json.loads(x) for x in r.stdout.splitlines()]
        assert len(lines) == 5
        for row in lines:
            assert row["type"] == "VehicleSpeed"
            assert row["key"] == "pothole/v1/sim-001/vehicle/test/speed"
            assert row["speed_mps"] == row["seq"] * 0.5
            assert row["source"] == "driver-can-vehicle" and row["stamp_ns"] > 0

        save = tmp_path / "saved"
        r = subprocess.run(
            pothole_cmd(
                "echo",
                "pothole/v1/sim-001/camera/test/frame",
                "--count",
                "2",
                "--timeout",
                "30",
                "--save",
                str(save),
                "--config",
                str(cfg),
            ),
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert r.returncode == 0, r.stderr
        frames = [json.loads(x) for x in r.stdout.splitlines()]
        assert frames[0]["image"] == {"dtype": "uint8", "shape": [100, 640, 3]}
        img = np.load(save / str(frames[0]["seq"]) / "image.npy")
        assert img.shape == (100, 640, 3) and (img == frames[0]["seq"] % 256).all()

        r = subprocess.run(
            pothole_cmd("health", "--json", "--wait", "2.5", "--config", str(cfg)),
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert r.returncode == 0, r.stderr
        procs = json.loads(r.stdout)["processes"]
        can = procs["driver-can-vehicle"]
        assert can["alive"] and can["state"] == "ok"
        assert can["outputs"]["speed"] > 1.0
        assert can["pid"] == pub.pid
        assert procs["driver-gps-main"] == {**procs["driver-gps-main"], "alive": False, "state": "down"}

        r = subprocess.run(
            pothole_cmd("health", "--once", "--wait", "1.5", "--config", str(cfg)),
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert r.returncode == 0
        row = next(x for x in r.stdout.splitlines() if x.startswith("driver-can-vehicle"))
        assert " yes " in row and " ok " in row
    finally:
        pub.send_signal(signal.SIGTERM)
        assert pub.wait(5) == 0


def test_echo_times_out_with_status_1_when_nothing_arrives(tmp_path: Path) -> None:
    cfg = make_config(tmp_path)
    r = subprocess.run(
        pothole_cmd("echo", "vehicle/none/speed", "--count", "1", "--timeout", "1", "--config", str(cfg)),
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 1
    assert r.stdout == ""
    assert "timed out with 0 of 1" in r.stderr


def test_bench_json_reports_figures_and_ratios() -> None:
    r = subprocess.run(
        pothole_cmd("bench", "--json", "messages.scan_58k_codec"), capture_output=True, text=True, timeout=120
    )
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    (b,) = out["benchmarks"]
    assert b["name"] == "messages.scan_58k_codec"
    assert b["measured"]["median"] > 0 and b["measured"]["p95"] >= b["measured"]["median"]
    assert b["ratio"] == b["measured"]["median"] / b["baseline"]["median"]
    r = subprocess.run(pothole_cmd("bench", "--list"), capture_output=True, text=True, timeout=60)
    assert "bus.frame_1280x720_typed_vs_raw" in r.stdout.split()
