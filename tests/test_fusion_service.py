"""End to end: `pothole sim render` a short drive, `pothole sim play` it into the real velodyne, gps and can
drivers with the real fusion service running, and collect its Observations over Zenoh."""

from __future__ import annotations

import re
import subprocess
import sys
import time
from pathlib import Path

import pytest
from harness import make_config, start, tool_bus, wait_for

from edge import keys
from edge.config import load_config
from edge.messages import Coverage, Health, Observation

ROOT = Path(__file__).resolve().parent.parent


@pytest.mark.timeout(150)
def test_sim_drive_through_drivers_and_fusion_service(tmp_path: Path) -> None:
    cfgpath = make_config(tmp_path)
    cfg = load_config(cfgpath)
    drive = tmp_path / "drive"
    subprocess.run(
        [
            sys.executable,
            "-m",
            "edge",
            "sim",
            "render",
            "--random",
            "3",
            "--length-m",
            "60",
            "--speed-mph",
            "30",
            "--seed",
            "7",
            "--out",
            str(drive),
            "--sensors",
            "truth,gnss,can,lidar",
            "--config",
            str(cfgpath),
        ],
        check=True,
        cwd=ROOT,
        timeout=120,
        capture_output=True,
    )
    procs = [
        start(tmp_path, "velodyne", "driver", "velodyne", "--name", "roof", "--config", str(cfgpath)),
        start(tmp_path, "gps", "driver", "gps", "--name", "main", "--config", str(cfgpath)),
        start(tmp_path, "can", "driver", "can", "--name", "vehicle", "--config", str(cfgpath)),
        start(tmp_path, "fusion", "service", "fusion", "--config", str(cfgpath)),
    ]
    bus = tool_bus(cfgpath)
    try:
        obs_sub = bus.subscribe(keys.observation(cfg.vehicle.id, "fusion"), Observation)
        cov_sub = bus.subscribe(keys.coverage(cfg.vehicle.id, "fusion"), Coverage)
        health_sub = bus.subscribe(keys.health(cfg.vehicle.id, "service-fusion"), Health)
        lidar_health = bus.subscribe(keys.health(cfg.vehicle.id, "driver-velodyne-roof"), Health)
        assert wait_for(lambda: health_sub.pending() > 0, 20), procs[3].log()
        time.sleep(1.0)
        play = subprocess.run(
            [sys.executable, "-m", "edge", "sim", "play", str(drive), "--config", str(cfgpath)],
            cwd=ROOT,
            timeout=90,
            capture_output=True,
        )
        assert play.returncode == 0, play.stderr[-2000:]
        time.sleep(1.5)
        obs = [r.msg for r in obs_sub.drain()]
        for p in procs:
            p.stop()  # the last Health of each goes out after its worker returned, the last watermark before it
        time.sleep(0.5)
        health = [r.msg for r in health_sub.drain()]
        lidar = [r.msg for r in lidar_health.drain()]
        covs = [r.msg for r in cov_sub.drain()]
    finally:
        bus.close()
        for p in procs:
            p.stop()
    finals = [o for o in obs if o.status == "final"]
    log = procs[3].log()
    assert finals, log[-3000:]
    assert 2 <= len(finals) <= 5, [(o.position_m, o.depth_max_m) for o in finals]
    for o in finals:
        assert o.pipeline == "fusion" and o.method == "profile" and o.evidence_jpeg is None  # no camera running
        assert o.depth_max_m is not None and 0.012 <= o.depth_max_m < 0.2
        assert o.newest_sweep_stamp_ns is not None and abs(o.stamp_ns - o.newest_sweep_stamp_ns) < 300_000_000
        assert o.outline_m.shape[0] >= 3 and o.coverage > 0.3 and 0 < o.confidence <= 1
        assert o.severity_fhwa in ("low", "moderate", "high")
    assert any(o.status == "provisional" for o in obs)  # warned before the final measurement
    assert health and "sweeps=" in health[-1].status
    # real time: the driver's published scans all reached fusion (a lost one is a gap in its seq), none dropped
    driver_rt, rt = lidar[-1].realtime, health[-1].realtime
    assert driver_rt is not None and rt is not None
    assert rt.unit == driver_rt.unit == "sweeps" and driver_rt.published > 30
    assert rt.received == driver_rt.published and rt.dropped == 0 and rt.processed == rt.received
    # the coverage watermark: advancing with the sweeps, each after the finals it covers; the last one at stop
    assert len(covs) >= 3 and [c.stamp_ns for c in covs] == sorted(c.stamp_ns for c in covs)
    assert all(c.pipeline == "fusion" and c.behind_s >= 0 for c in covs)
    assert covs[-1].stamp_ns >= max(o.stamp_ns for o in finals) and covs[-1].behind_s == 0.0
    assert covs[-1].distance_m > 40.0  # odometry travel of a 60 m drive
    # every scan the driver published was processed, the last ones at stop if the service ran behind
    published = re.search(r"stopped data=\d+ .* scans=(\d+)", procs[0].log())
    counted = re.search(r"fusion stopping: sweeps=(\d+) .*scans_dropped=(\d+) .*no_odometry=(\d+) bad_scan=(\d+)", log)
    assert published and counted, (procs[0].log()[-500:], log[-1000:])
    sweeps, dropped, no_odo, bad = (int(g) for g in counted.groups())
    assert dropped == 0 and sweeps + no_odo + bad == int(published.group(1)), (published.group(0), counted.group(0))
