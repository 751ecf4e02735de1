"""`pothole health` (edge/cli/cmd_health.py): each process's state, the reason when it is degraded, the real-time
counters; on real processes over a real Zenoh session, and the table and reason built from real Health messages."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

from can_helpers import PROCESS, can_config, start_driver, tool_bus, wait_alive
from harness import pothole_cmd, wait_for

from edge import keys
from edge.cli.cmd_health import format_table, gather, reason
from edge.config import load_config, process_names
from edge.messages import Health, HealthState, RealTime


def health(state: HealthState, status: str = "", shedding: str = "", last_error: str = "") -> Health:
    rt = RealTime(
        unit="frames", received=90, processed=60, dropped=2, shed=28, published=60, lag_s=0.31, shedding=shedding
    )
    return Health(
        stamp_ns=1,
        recv_mono_ns=1,
        seq=0,
        source="p",
        process="p",
        state=state,
        pid=7,
        uptime_s=1.0,
        status=status,
        last_error=last_error,
        realtime=rt,
    )


def test_the_reason_of_a_degraded_process_is_its_status_and_what_it_sheds() -> None:
    assert reason(health("ok", "all fine", shedding="")) == ""
    assert reason(health("degraded", "camera front: shedding: 0.4 s behind", "0.4 s behind")) == (
        "camera front: shedding: 0.4 s behind"  # the status says it already
    )
    assert reason(health("degraded", "detector: behind", "every 2nd frame")) == (
        "detector: behind; shedding: every 2nd frame"
    )
    assert reason(health("error", last_error="dbc: missing.dbc")) == "last error: dbc: missing.dbc"
    assert reason(health("degraded")) == "(no reason given)"


def test_the_table_shows_the_counters_and_the_reason_under_the_row() -> None:
    h = health("degraded", "camera front: shedding: 0.40 s behind", "0.40 s behind")
    rows = {
        "driver-camera-front": {
            "alive": True,
            "state": h.state,
            "reason": reason(h),
            "device": "open",
            "inputs": {"frames": 30.0},
            "outputs": {"frames": 10.0},
            "realtime": {"unit": "frames", "received": 90, "processed": 60, "dropped": 2, "shed": 28, "lag_s": 0.31},
            "errors": {},
            "last_error": "",
        },
        "service-tracker": {
            "alive": False,
            "state": "down",
            "reason": "",
            "device": "",
            "inputs": {},
            "outputs": {},
            "realtime": None,
            "errors": {},
            "last_error": "",
        },
    }
    header, _rule, cam, why, tracker = format_table(rows).splitlines()
    for name, width, value in (("recv", 8, "90"), ("proc", 8, "60"), ("drop", 6, "2"), ("shed", 6, "28")):
        at = header.index(f"{name:>{width}}")
        assert cam[at : at + width].strip() == value, name
    at = header.index(f"{'lag':>7}")
    assert cam[at : at + 7].strip() == "0.31s" and tracker[at : at + 7].strip() == "-"
    assert why.split() == ["degraded:", "camera", "front:", "shedding:", "0.40", "s", "behind"]
    assert tracker.split()[1:3] == ["no", "down"]


def test_a_can_driver_without_its_adapter_is_degraded_with_the_reason(tmp_path: Path) -> None:
    cfg = can_config(tmp_path)
    with tool_bus(cfg) as bus:
        sub = bus.subscribe(keys.health("sim-001", PROCESS), Health)
        with start_driver(tmp_path, cfg) as drv:
            wait_alive(bus)

            def degraded() -> bool:
                return any(h.msg.state == "degraded" and h.msg.realtime is not None for h in sub.drain())

            assert wait_for(degraded, 15), drv.log()
            rows = gather(bus, process_names(load_config(cfg)), 2.5)
            out = subprocess.run(
                pothole_cmd("health", "--json", "--wait", "2.5", "--config", str(cfg)),
                capture_output=True,
                text=True,
                timeout=60,
            )
            assert drv.stop() == 0
    assert out.returncode == 0, out.stderr
    for row in (rows[PROCESS], json.loads(out.stdout)["processes"][PROCESS]):
        assert row["alive"] and row["state"] == "degraded"
        assert "disconnected" in row["reason"] and str(load_config(cfg).can["vehicle"].channel) in row["reason"]
        assert row["realtime"]["unit"] == "can_frames" and row["realtime"]["received"] == 0
    assert rows["service-tracker"]["state"] == "down" and rows["service-tracker"]["reason"] == ""
