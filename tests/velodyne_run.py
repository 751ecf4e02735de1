"""Helpers for the Velodyne process tests: run the real driver process, replay a capture into it, collect."""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import velodyne_decoder as vd
from harness import make_config, start, tool_bus, wait_for

from drivers.velodyne_decode import reference_config
from edge import keys
from edge.config import load_config
from edge.messages import Health, LidarPosition, LidarScan
from tools.replay_pcap import main as replay_main


@dataclass
class DriverRun:
    scans: list[LidarScan]
    positions: list[LidarPosition]
    health: Health | None
    log: str
    rc: int
    config: Path


def lidar_patch(model: str, **fields: Any) -> Any:
    def patch(raw: dict[str, Any]) -> None:
        raw["lidar"]["roof"].update({"model": model, "min_range_m": 0.5, "max_range_m": 120.0, **fields})

    return patch


def run_driver(
    tmp_path: Path,
    pcaps: list[Path],
    model: str,
    expect_scans: int,
    rate: float = 4.0,
    label: str = "velodyne",
    **fields: Any,
) -> DriverRun:
    """Start `pothole driver velodyne --name roof`, replay ``pcaps`` into it over UDP, stop it with SIGTERM."""
    cfg_path = make_config(tmp_path, lidar_patch(model, **fields), name=f"{label}.toml")
    cfg = load_config(cfg_path)
    lidar = cfg.lidar["roof"]
    proc_name = "driver-velodyne-roof"
    with tool_bus(cfg_path) as bus:
        sub = bus.subscribe(keys.lidar_scan(cfg.vehicle.id, "roof"), LidarScan, latest=False)
        psub = bus.subscribe(keys.lidar_position(cfg.vehicle.id, "roof"), LidarPosition, latest=False)
        hsub = bus.subscribe(keys.health(cfg.vehicle.id, proc_name), Health, latest=False)
        proc = start(tmp_path, label, "driver", "velodyne", "--name", "roof", "--config", str(cfg_path))
        try:

            def bound() -> bool:  # the sockets are bound once the driver reports a device state
                r = hsub.recv(timeout=0.2)
                return r is not None and r.msg.device_state in ("no data", "receiving")

            assert wait_for(bound, 20), f"the driver did not come up:\n{proc.log()}"
            for pcap in pcaps:
                argv = [
                    str(pcap),
                    "--rate",
                    str(rate),
                    "--data-port",
                    str(lidar.data_port),
                    "--position-port",
                    str(lidar.position_port),
                ]
                assert replay_main(argv) == 0
            scans: list[LidarScan] = []
            wait_for(lambda: bool(scans.extend(r.msg for r in sub.drain())) or len(scans) >= expect_scans, 10)
            time.sleep(1.3)  # one more health period, so the counts include everything sent
            scans.extend(r.msg for r in sub.drain())
            healths = [r.msg for r in hsub.drain()]
            positions = [r.msg for r in psub.drain()]
        finally:
            rc = proc.stop()
    return DriverRun(scans, positions, healths[-1] if healths else None, proc.log(), rc, cfg_path)


def reference_scans(
    pcap: Path, model: str, cut_angle_deg: float = 0.0, min_range_m: float = 0.5, max_range_m: float = 120.0
) -> list[np.ndarray]:
    """velodyne-decoder's own decode of the file, with the driver's settings."""
    return [r.points for r in vd.read_pcap(str(pcap), reference_config(model, cut_angle_deg, min_range_m, max_range_m))]
