"""Fusion fed sweeps faster than its detection runs (``[fusion].detect_delay_s``, the test-only knob: every
detection job sleeps 1 s, some ten times what the drive's sweeps allow): the real Velodyne, GPS and CAN drivers,
the real fusion service, `pothole sim play` of a rendered drive. No sweep is dropped (fusion received every scan
the driver published), every pothole of the drive is found, later: each final observation comes out at least the
delay after its sweep, and the coverage watermark lags the sweeps, then catches up before the service stops."""

from __future__ import annotations

import json
import re
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
from harness import make_config, start, tool_bus, wait_for

from edge import keys
from edge.config import load_config
from edge.messages import Coverage, Health, Observation
from tools.sim import matcher, truth
from tools.sim.placed import placed_by_truth
from tools.sim.scenario import random_scenario

ROOT = Path(__file__).resolve().parent.parent
DELAY_S = 1.0


def _slow_detection(raw: dict[str, Any]) -> None:
    raw.setdefault("fusion", {})["detect_delay_s"] = DELAY_S


@pytest.mark.timeout(240)
def test_slow_detection_drops_no_sweep_and_finds_every_pothole_later(tmp_path: Path) -> None:
    cfgpath = make_config(tmp_path, _slow_detection)
    cfg = load_config(cfgpath)
    v = cfg.vehicle.id
    drive = tmp_path / "drive"
    args = ["--random", "3", "--length-m", "60", "--speed-mph", "30", "--seed", "7"]
    render = [
        "sim",
        "render",
        *args,
        "--out",
        str(drive),
        "--sensors",
        "truth,gnss,can,lidar",
        "--config",
        str(cfgpath),
    ]
    subprocess.run(
        [sys.executable, "-m", "edge", *render],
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
    stopped: list[int] = []
    try:
        obs_sub = bus.subscribe(keys.observation(v, "fusion"), Observation)
        cov_sub = bus.subscribe(keys.coverage(v, "fusion"), Coverage)
        fusion_health = bus.subscribe(keys.health(v, "service-fusion"), Health)
        lidar_health = bus.subscribe(keys.health(v, "driver-velodyne-roof"), Health)
        assert wait_for(lambda: fusion_health.pending() > 0 and lidar_health.pending() > 0, 20), procs[3].log()
        time.sleep(1.0)
        play = subprocess.run(
            [sys.executable, "-m", "edge", "sim", "play", str(drive), "--config", str(cfgpath)],
            cwd=ROOT,
            timeout=90,
            capture_output=True,
            text=True,
        )
        assert play.returncode == 0, play.stderr[-2000:]
        wall_start_s = float(json.loads(play.stdout.strip().splitlines()[-1])["wall_start_s"])
        covs: list[Coverage] = []
        statuses: list[str] = []

        def caught_up() -> bool:  # nothing left to detect, and the watermark within a few sweeps of the last
            covs.extend(r.msg for r in cov_sub.drain())
            statuses.extend(r.msg.status for r in fusion_health.drain())
            done = bool(statuses) and "jobs_pending=0 " in statuses[-1]
            return done and bool(covs) and covs[-1].behind_s <= 0.3

        assert not caught_up(), (covs[-3:], statuses[-1:])  # the sweeps are over, detection is not
        assert wait_for(caught_up, 60, interval=0.2), (covs[-3:], statuses[-1:], procs[3].log()[-3000:])
        obs = list(obs_sub.drain())
        stopped = [p.stop() for p in procs]  # the last Health of each goes out after its worker returned
        time.sleep(0.5)
        healths = [r.msg for r in fusion_health.drain()]
        lidar = [r.msg for r in lidar_health.drain()]
    finally:
        bus.close()
        for p in procs:
            p.stop()
    log = procs[3].log()
    assert stopped == [0, 0, 0, 0], log[-2000:]
    # no sweep dropped: every scan the driver published reached fusion and went through the per-sweep path
    published = lidar[-1].realtime
    rt = healths[-1].realtime
    assert published is not None and rt is not None, (lidar[-1], healths[-1])
    assert published.published > 30 and rt.received == published.published, (published, rt)
    assert rt.dropped == 0 and rt.processed == rt.received and rt.unit == "sweeps"
    assert re.search(r"fusion stopping: .* detection_overrun=0 .* unfinished_at_stop=0", log), log[-1500:]
    assert "sweeps dropped" not in healths[-1].status and "detection overrun" not in healths[-1].status
    # every pothole found ...
    sc = random_scenario(3, 7, 30.0, 60.0)
    finals = [r for r in obs if r.msg.status == "final"]
    found = placed_by_truth(sc, [r.msg for r in finals], "fusion", wall_start_s)
    res = matcher.match(truth.read(drive / "truth.json"), found)
    goal = [
        p
        for p in truth.read(drive / "truth.json")["potholes"]
        if truth.in_goal_class(p["diameter_m"], p["depth_max_m"])
    ]
    assert goal and {p["id"] for p in goal} <= {m.truth_id for m in res.pairs}, (goal, res.pairs)
    # ... later: each final observation left at least the delay after its sweep (receipt, on the host clock)
    mono_to_wall = time.time() - time.monotonic()
    lateness = [r.arrival_mono_ns / 1e9 + mono_to_wall - r.msg.stamp_ns / 1e9 for r in finals]
    assert min(lateness) >= 0.9 * DELAY_S, lateness
    # the watermark lagged the sweeps while they came, never went back, and caught up once they stopped
    stamps = [c.stamp_ns for c in covs]
    assert stamps == sorted(stamps) and len(covs) >= 3
    assert max(c.behind_s for c in covs) >= 1.0, [c.behind_s for c in covs]
