"""What fusion's health says about keeping up (services/fusion.py's status, on a real Zenoh session and the real
pipeline and backlog, no thread started): detection that fell further behind than `[fusion].detection_backlog_m`
is an overrun, counted, and the state turns degraded with the reason; a sweep lost on the way too; RealTime
carries the counts."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from harness import make_config, tool_bus

from edge import keys
from edge.config import load_config
from edge.messages import Coverage, LidarScan, Observation, VehicleSpeed
from edge.runtime import Process
from services import fusion
from services.fusion_pipeline.intake import SweepIntake
from services.fusion_pipeline.pipeline import Accumulated, BandJob, FusionPipeline, Mark


def _small_backlog(raw: dict[str, Any]) -> None:
    raw.setdefault("fusion", {})["detection_backlog_m"] = 10.0


def _sweep(pipe: FusionPipeline, distance_m: float, t_ns: int) -> Accumulated:
    """A sweep's worth of jobs (both bands) at ``distance_m`` of travel, as the per-sweep path schedules them."""
    jobs = [
        BandJob(band, line, 2.0, (distance_m, 0.0, 0.0), t_ns, t_ns, "pps", 0, distance_m)
        for band, line in (("final", pipe.cfg.final_x_m), ("provisional", pipe.cfg.provisional_x_m))
    ]
    return Accumulated(jobs, Mark(t_ns, distance_m, "pps"), t_ns, distance_m)


def test_overrun_and_lost_sweeps_make_fusion_degraded(tmp_path: Path) -> None:
    cfgpath = make_config(tmp_path, _small_backlog)
    cfg = load_config(cfgpath)
    proc = Process("service-fusion", cfg)
    pipe = FusionPipeline.from_config(cfg)
    for k in range(5):  # odometry, so the status is past "starting"
        pipe.on_speed(
            VehicleSpeed(stamp_ns=k * 20_000_000, recv_mono_ns=0, seq=k, source="t", clock="host", speed_mps=13.0)
        )
    pipe.counters.sweeps = 30
    with tool_bus(cfgpath) as bus:
        det = fusion.DetectionThread(
            proc,
            pipe,
            bus.publisher(keys.observation(cfg.vehicle.id, "fusion"), Observation),
            bus.publisher(keys.coverage(cfg.vehicle.id, "fusion"), Coverage),
        )
        scans = bus.subscribe(keys.lidar_scan(cfg.vehicle.id, cfg.fusion.lidar), LidarScan)
        intake = SweepIntake()
        now = time.time_ns()
        fusion._status(proc, pipe, det, intake, scans, True, None)
        assert proc.health.state == "ok", proc.health.status
        for i in range(20):  # 2 m a sweep, nothing run: 40 m behind a 10 m cap
            det.backlog.push(_sweep(pipe, 15.0 + 2.0 * i, now + i * 100_000_000))
        for seq in (0, 1, 4):  # two sweeps lost on the way
            intake.scan("driver-velodyne-roof", seq, now, now)
        fusion._status(proc, pipe, det, intake, scans, True, None)
    rt = proc.health.realtime
    assert proc.health.state == "degraded"
    assert "detection overrun" in proc.health.status and "2 sweeps dropped" in proc.health.status
    b = det.backlog.counters
    assert b.overrun > 0 and b.overrun_m == 2.0 * b.overrun / 2  # both bands' jobs dropped, 2 m of final band each
    behind_s, behind_m = det.backlog.behind()
    assert behind_m <= 10.0 and f"detection_behind={behind_s:.1f}s/{behind_m:.0f}m" in proc.health.status
    assert rt is not None and rt.unit == "sweeps" and rt.dropped == 2 and rt.processed == 3 and rt.shed == 0
