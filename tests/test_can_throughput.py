"""The CAN driver fed a loaded bus as fast as the interface delivers it: no configured frame lost, every frame
counted (unknown ids filtered and counted), the counters in health's RealTime.

Through a real interface both ways the machine allows (there is no vcan here): the driver process reading the
fake slcan adapter on a pty (the vehicle's path, bulk reader and filters), and the driver loop on python-can's
virtual bus (an interface without native filters: the driver's own lookup by id does the filtering).
"""

from __future__ import annotations

import random
import threading
import time
import uuid
from pathlib import Path

import can
import cantools
from can_helpers import PROCESS, can_config, channel_of, start_driver, tool_bus, wait_alive
from datapath import test_data
from harness import collect, wait_for
from test_can_driver import counts_in_log

from drivers.can import CAN_ERR_CRTL, CAN_ERR_CRTL_RX_OVERFLOW, CanDriver, filters_natively
from drivers.can_decode import toyota_checksum
from edge import keys
from edge.bus import Bus
from edge.config import load_config
from edge.messages import Health, VehicleSpeed
from edge.runtime import Process
from tools.slcan_adapter import FakeSlcanAdapter

OTHER_IDS = [0x100 + 7 * k for k in range(60)]


def loaded_bus(n: int, seed: int = 8) -> list[can.Message]:
    """A busy Toyota bus: SPEED one frame in 80, KINEMATICS and WHEEL_SPEEDS one in 50, the rest other ids."""
    rng = random.Random(seed)
    out = []
    for i in range(n):
        if i % 80 == 0:
            raw = rng.randrange(20000)
            body = bytes([0, 0, 0, 0, i & 0xFF, raw >> 8, raw & 0xFF])
            out.append(
                can.Message(
                    arbitration_id=0xB4, is_extended_id=False, data=body + bytes([toyota_checksum(0xB4, body + b"\0")])
                )
            )
        elif i % 50 == 1:
            out.append(can.Message(arbitration_id=0x24, is_extended_id=False, data=bytes([2, 5]) + bytes(6)))
        elif i % 50 == 26:
            out.append(can.Message(arbitration_id=0xAA, is_extended_id=False, data=bytes.fromhex("1A6F1A6F1A6F1A6F")))
        elif i % 997 == 500:  # an unknown 29-bit id that shares its low bits with SPEED
            out.append(can.Message(arbitration_id=0x1F0000B4, is_extended_id=True, data=rng.randbytes(8)))
        else:
            out.append(can.Message(arbitration_id=rng.choice(OTHER_IDS), is_extended_id=False, data=rng.randbytes(8)))
    return out


def expected_speeds(frames: list[can.Message]) -> list[float]:
    opendbc = cantools.database.load_file(str(test_data("can", "toyota_tnga_k_pt_generated.dbc")), strict=False)
    assert isinstance(opendbc, cantools.database.can.Database)
    return [
        opendbc.decode_message(0xB4, m.data)["SPEED"] / 3.6
        for m in frames
        if m.arbitration_id == 0xB4 and not m.is_extended_id
    ]


def kinds(frames: list[can.Message]) -> dict[str, int]:
    ids = [(m.arbitration_id, m.is_extended_id) for m in frames]
    return {
        "speed": ids.count((0xB4, False)),
        "yaw": ids.count((0x24, False)),
        "ignored": ids.count((0xAA, False)),  # WHEEL_SPEEDS: known, not the configured source
        "unknown": sum(1 for i in ids if i not in ((0xB4, False), (0x24, False), (0xAA, False))),
    }


def test_a_loaded_bus_at_full_speed_through_slcan_loses_no_configured_frame(tmp_path: Path) -> None:
    frames = loaded_bus(24_000)  # 6 s of a 4,000 frames/s bus, written as fast as the pty takes it
    want = kinds(frames)
    expected = expected_speeds(frames)
    cfg = can_config(tmp_path)
    with FakeSlcanAdapter(channel_of(cfg)) as adapter, tool_bus(cfg) as bus:
        speeds = bus.subscribe(keys.vehicle_speed("sim-001", "vehicle"), VehicleSpeed, depth=10 * len(expected))
        health = bus.subscribe(keys.health("sim-001", PROCESS), Health, depth=1000)
        with start_driver(tmp_path, cfg) as drv:
            wait_alive(bus)
            assert adapter.wait_open(10), drv.log()
            writer = threading.Thread(target=adapter.inject_many, args=(frames,), daemon=True)
            writer.start()
            got = collect(speeds, len(expected), timeout=60)
            writer.join(30)
            seen: list[Health] = []

            def all_counted() -> bool:
                seen.extend(h.msg for h in health.drain())
                return any(h.realtime is not None and h.realtime.received == len(frames) for h in seen)

            assert wait_for(all_counted, 15), ([h.realtime for h in seen[-3:]], drv.log()[-4000:])
            assert drv.stop() == 0, drv.log()
        time.sleep(0.5)
        seen.extend(h.msg for h in health.drain())
    assert [r.msg.speed_mps for r in got] == expected  # every SPEED frame, in order, as cantools decodes it
    assert [r.msg.seq for r in got] == list(range(len(expected)))
    counts = counts_in_log(drv.log())
    assert counts["frames"] == len(frames)
    assert {k: counts.get(k, 0) for k in want} == want
    assert counts["published"] == len(expected)
    assert "filters=B4/7FF AA/7FF 24/7FF" in drv.log()  # the reader filtered by id
    final = seen[-1]
    assert final.state == "stopping" and final.realtime is not None
    rt = final.realtime
    assert (rt.unit, rt.received, rt.processed, rt.dropped, rt.published) == (
        "can_frames",
        len(frames),
        len(frames),
        0,
        len(expected),
    )
    assert final.errors == {}
    assert final.input_rates["frames"] > 0


def test_python_can_virtual_bus_frames_are_filtered_by_the_drivers_lookup_and_counted(tmp_path: Path) -> None:
    channel = f"pothole-test-{uuid.uuid4().hex}"
    cfg = load_config(can_config(tmp_path, interface="virtual", channel=channel))
    frames = loaded_bus(6000, seed=9)
    bad = speed_with_bad_checksum()
    frames.insert(100, bad)
    overflow = can.Message(
        arbitration_id=CAN_ERR_CRTL, is_error_frame=True, data=bytes([0, CAN_ERR_CRTL_RX_OVERFLOW, 0, 0, 0, 0, 0, 0])
    )
    frames.insert(200, overflow)
    want = kinds([m for m in frames if not m.is_error_frame])
    want["speed"] -= 1  # the one with a bad checksum
    expected = expected_speeds([m for m in frames if m is not bad and not m.is_error_frame])
    producer, consumer = Bus(cfg, PROCESS), Bus(cfg, None)
    proc = Process(PROCESS, cfg)
    proc.bus = producer
    try:
        speeds = consumer.subscribe(keys.vehicle_speed("sim-001", "vehicle"), VehicleSpeed, depth=10_000)
        time.sleep(1.0)  # the sessions connect
        driver = CanDriver(proc, "vehicle")
        worker = threading.Thread(target=driver.run, daemon=True)
        worker.start()
        assert wait_for(lambda: driver.rx.bus is not None, 10)
        assert driver.rx.bus is not None and not filters_natively(driver.rx.bus)
        with can.Bus(interface="virtual", channel=channel) as sender:
            for m in frames:
                sender.send(m)
        assert wait_for(lambda: driver.counts["frames"] >= len(frames) - 1, 30), driver.counts
        got = collect(speeds, len(expected), timeout=20)
        proc.stop()
        worker.join(5)
    finally:
        consumer.close()
        producer.close()
    assert [r.msg.speed_mps for r in got] == expected
    c = driver.counts
    assert c["frames"] == len(frames) - 1  # the error frame is not a data frame
    assert {k: c[k] for k in want} == want and c["checksum"] == 1
    assert c["error_frame"] == 1 and c["overflow"] == 1
    rt = proc.health.realtime
    assert rt is not None and rt.shedding == "" and rt.unit == "can_frames"
    assert (rt.received, rt.processed, rt.dropped, rt.published) == (c["frames"], c["frames"], 1, len(expected))
    _, _, errors, last_error, _, _, _ = proc.health.snapshot()
    assert errors == {"checksum": 1} and "checksum" in last_error


def speed_with_bad_checksum() -> can.Message:
    body = bytes([0, 0, 0, 0, 1, 0x0E, 0x10])
    bad = (toyota_checksum(0xB4, body + b"\0") + 1) & 0xFF
    return can.Message(arbitration_id=0xB4, is_extended_id=False, data=body + bytes([bad]))
