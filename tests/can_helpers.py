"""Shared by the CAN tests: a CAN-driver config, the driver process, waiting until it is on the bus."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from harness import Proc, make_config, start, tool_bus

from edge import keys
from edge.bus import Bus
from edge.config import load_config

PROCESS = "driver-can-vehicle"


def can_config(tmp_path: Path, **can: Any) -> Path:
    def patch(raw: dict[str, Any]) -> None:
        c = raw["can"]["vehicle"]
        c.update(reconnect_max_s=0.3, slcan_open_delay_s=0.0)
        c.update(can)

    return make_config(tmp_path, patch)


def channel_of(cfgpath: Path) -> Path:
    return Path(load_config(cfgpath).can["vehicle"].channel)


def start_driver(tmp_path: Path, cfgpath: Path, label: str = "can") -> Proc:
    return start(tmp_path, label, "driver", "can", "--name", "vehicle", "--config", str(cfgpath))


def wait_alive(bus: Bus, timeout: float = 15.0) -> None:
    """Until the driver's liveliness token is seen (its Zenoh session reaches ours)."""
    deadline = time.monotonic() + timeout
    key = keys.liveliness(bus.vehicle, PROCESS)
    while time.monotonic() < deadline:
        if key in bus.alive(key, timeout=0.5):
            time.sleep(0.3)  # let the driver's publisher/subscriber declarations propagate too
            return
        time.sleep(0.1)
    raise AssertionError(f"{PROCESS} not alive within {timeout} s")


__all__ = ["PROCESS", "can_config", "channel_of", "start_driver", "tool_bus", "wait_alive"]
