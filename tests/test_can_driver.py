"""The CAN driver as the vehicle runs it: python-can slcan on a pty whose other side is the fake adapter."""

from __future__ import annotations

import math
import re
import subprocess
import time
from pathlib import Path

import can
import cantools
from can_helpers import PROCESS, can_config, channel_of, start_driver, tool_bus, wait_alive
from datapath import test_data
from harness import collect, pothole_cmd, wait_for

from drivers.can_decode import toyota_checksum
from edge import keys
from edge.messages import Health, VehicleSpeed
from tools.slcan_adapter import FakeSlcanAdapter

YAW_FRAME = bytes.fromhex("0205000000000000")  # YAW_RATE raw 0x205 = 517 -> 517 * 0.244 - 125 deg/s


def speed_msg(kmh_raw: int, corrupt: bool = False) -> can.Message:
    body = bytes([0, 0, 0, 0, kmh_raw & 0xFF, kmh_raw >> 8, kmh_raw & 0xFF])
    check = toyota_checksum(0xB4, body + b"\0") ^ (0x5A if corrupt else 0)
    return can.Message(arbitration_id=0xB4, is_extended_id=False, data=body + bytes([check]))


def counts_in_log(text: str) -> dict[str, int]:
    line = [ln for ln in text.splitlines() if "drivers.can: counts " in ln][-1]
    return {k: int(v) for k, v in re.findall(r"(\w+)=(\d+)", line.split("counts ", 1)[1])}


def test_toyota_speed_listen_only_checksums_echo_and_sigterm(tmp_path: Path) -> None:
    cfg = can_config(tmp_path)
    opendbc = cantools.database.load_file(str(test_data("can", "toyota_tnga_k_pt_generated.dbc")), strict=False)
    assert isinstance(opendbc, cantools.database.can.Database)
    with FakeSlcanAdapter(channel_of(cfg)) as adapter, tool_bus(cfg) as bus:
        speeds = bus.subscribe(keys.vehicle_speed("sim-001", "vehicle"), VehicleSpeed)
        health = bus.subscribe(keys.health("sim-001", PROCESS), Health)
        with start_driver(tmp_path, cfg) as drv:
            wait_alive(bus)
            assert adapter.wait_open(10), drv.log()
            assert wait_for(lambda: adapter.mode == "listen_only", 2)
            frames: list[can.Message] = [can.Message(arbitration_id=0x24, is_extended_id=False, data=YAW_FRAME)]
            expected: list[float] = []
            bad = unknown = 0
            for i in range(240):
                corrupt = i % 4 == 3
                msg = speed_msg(100 * i + 7, corrupt)
                frames.append(msg)
                if corrupt:
                    bad += 1
                else:
                    expected.append(opendbc.decode_message(0xB4, msg.data)["SPEED"] / 3.6)
                if i % 5 == 0:
                    frames.append(can.Message(arbitration_id=0x3E8, is_extended_id=False, data=b"\x01\x02"))
                    unknown += 1
            adapter.inject_many(frames)
            got = collect(speeds, len(expected), timeout=15)
            assert [r.msg.speed_mps for r in got] == expected
            yaw = math.radians(opendbc.decode_message(0x24, YAW_FRAME)["YAW_RATE"])
            assert all(r.msg.yaw_rate_rps == yaw for r in got)  # sent within yaw_max_age_s of the yaw frame
            assert all(r.msg.signal == "SPEED.SPEED" and r.msg.source == PROCESS for r in got)
            assert [r.msg.seq for r in got] == list(range(len(expected)))

            def checksum_errors_in_health() -> bool:
                return any(h.msg.errors.get("checksum") == bad for h in health.drain())

            assert wait_for(checksum_errors_in_health, 5)

            # `pothole echo` shows the speeds
            echo = subprocess.Popen(
                pothole_cmd("echo", "vehicle/vehicle/speed", "--count", "3", "--timeout", "20", "--config", str(cfg)),
                stdout=subprocess.PIPE,
                stderr=subprocess.DEVNULL,
                text=True,
            )
            deadline = time.monotonic() + 20
            while echo.poll() is None and time.monotonic() < deadline:
                adapter.inject(speed_msg(3600))
                time.sleep(0.05)
            out, _ = echo.communicate(timeout=5)
            lines = [ln for ln in out.splitlines() if ln.strip()]
            assert len(lines) == 3 and all('"speed_mps":10.0' in ln for ln in lines), out

            rc = drv.stop()
            assert rc == 0, drv.log()
        counts = counts_in_log(drv.log())
        assert counts["checksum"] == bad
        assert counts["unknown"] == unknown
        assert counts["published"] == counts["speed"] >= len(expected) + 3
        assert "stopped" in drv.log()
        # listen-only: nothing was ever sent, not even tried, and the channel was opened with L, never O
        assert adapter.sent == [] and adapter.refused == []
        assert "L" in adapter.commands and "O" not in adapter.commands
        assert wait_for(lambda: adapter.commands[-1] == "C", 2)


def test_unplugged_adapter_shows_in_health_and_is_retried_with_decimation(tmp_path: Path) -> None:
    cfg = can_config(tmp_path, decimation=3, protocol="toyota", toyota_speed="WHEEL_SPEEDS")
    link = channel_of(cfg)
    wheels = can.Message(arbitration_id=0xAA, is_extended_id=False, data=bytes.fromhex("2837283728372837"))
    with tool_bus(cfg) as bus:
        speeds = bus.subscribe(keys.vehicle_speed("sim-001", "vehicle"), VehicleSpeed)
        health = bus.subscribe(keys.health("sim-001", PROCESS), Health)
        with start_driver(tmp_path, cfg) as drv:
            wait_alive(bus)

            def device_state(pred: str) -> bool:
                return any(h.msg.device_state.startswith(pred) for h in health.drain())

            assert wait_for(lambda: device_state("disconnected"), 5), drv.log()  # no adapter plugged in yet
            adapter = FakeSlcanAdapter(link)
            assert adapter.wait_open(10), drv.log()
            adapter.inject_many([wheels] * 9)
            got = collect(speeds, 10, timeout=1.5)
            assert len(got) == 3  # frames 1, 4 and 7 of 9
            assert all(r.msg.speed_mps == (35.28 * 4 / 4) / 3.6 and r.msg.signal == "WHEEL_SPEEDS.mean" for r in got)
            adapter.close()  # unplugged
            assert wait_for(lambda: device_state("disconnected"), 5), drv.log()
            adapter = FakeSlcanAdapter(link)  # plugged back in
            try:
                assert adapter.wait_open(10), drv.log()
                assert wait_for(lambda: device_state("open"), 5)
                adapter.inject_many([wheels] * 3)
                again = collect(speeds, 1, timeout=5)
                assert len(again) == 1 and again[0].msg.seq == 3
                assert drv.stop() == 0
            finally:
                adapter.close()
    assert "lost" in drv.log()


def test_bad_dbc_is_reported_in_health_not_a_crash(tmp_path: Path) -> None:
    cfg = can_config(tmp_path, dbc=str(tmp_path / "missing.dbc"))
    with tool_bus(cfg) as bus:
        health = bus.subscribe(keys.health("sim-001", PROCESS), Health)
        with start_driver(tmp_path, cfg) as drv:

            def reported() -> bool:
                return any(h.msg.state == "error" and "missing.dbc" in h.msg.status for h in health.drain())

            assert wait_for(reported, 15), drv.log()
            assert drv.popen.poll() is None  # still running, reporting the problem
            assert drv.stop() == 0
