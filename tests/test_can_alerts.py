"""Alerts published on Zenoh come out of the CAN driver as the documented frames of the alert DBC."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import cantools
import pytest
from can_helpers import can_config, channel_of, start_driver, tool_bus, wait_alive

from drivers.can_alert import AlertEncoder
from drivers.can_decode import dbc_path
from edge import keys
from edge.messages import Alert
from tools.slcan_adapter import FakeSlcanAdapter


def alert(seq: int, **kw: Any) -> Alert:
    fields: dict[str, Any] = dict(
        kind="known", distance_m=123.4, time_to_reach_s=8.25, severity="high", lateral_offset_m=-0.42, uuid="u-1"
    )
    fields.update(kw)
    return Alert(stamp_ns=time.time_ns(), recv_mono_ns=time.monotonic_ns(), seq=seq, source="test", **fields)


def alert_db() -> cantools.database.can.Database:
    db = cantools.database.load_file(str(dbc_path("builtin:pothole_alert")))
    assert isinstance(db, cantools.database.can.Database)
    return db


def test_alert_frames_are_the_documented_ids_and_values() -> None:
    db = alert_db()
    car = AlertEncoder("car").encode(alert(300))
    assert (car.arbitration_id, car.is_extended_id, len(car.data)) == (0x5F0, False, 8)
    d = db.decode_message("POTHOLE_ALERT_CAR", car.data)
    assert d["AlertKind"] == "known" and d["Severity"] == "high"
    assert d["DistanceAhead"] == pytest.approx(123.4) and d["TimeToReach"] == pytest.approx(8.25)
    assert d["LateralOffset"] == pytest.approx(-0.42) and d["Counter"] == 300 & 0xFF
    truck = AlertEncoder("j1939", 0x2A).encode(alert(1, time_to_reach_s=None, severity="minor", kind="new"))
    assert (truck.arbitration_id, truck.is_extended_id) == (0x18FFA02A, True)  # prio 6, PGN 0xFFA0, SA 0x2A
    d = db.decode_message("POTHOLE_ALERT_J1939", truck.data)
    assert d["TimeToReach"] == "NotAvailable" and d["Severity"] == "low" and d["AlertKind"] == "new"
    far = AlertEncoder("car").encode(alert(2, distance_m=1e6, severity="???"))
    d = db.decode_message("POTHOLE_ALERT_CAR", far.data)
    assert d["DistanceAhead"] == pytest.approx(6425.5) and d["Severity"] == "unknown"
    with pytest.raises(ValueError, match="source address"):
        AlertEncoder("j1939", None)


@pytest.mark.parametrize(("frame", "arbitration_id"), [("car", 0x5F0), ("j1939", 0x18FFA02A)])
def test_alert_on_zenoh_comes_out_on_the_transmit_bus(tmp_path: Path, frame: str, arbitration_id: int) -> None:
    display = tmp_path / "run" / "can-display"
    transmit = {"interface": "slcan", "channel": str(display), "bitrate": 250000, "frame": frame}
    if frame == "j1939":
        transmit["j1939_source_address"] = 0x2A
    cfg = can_config(tmp_path, transmit=transmit)
    with (
        FakeSlcanAdapter(channel_of(cfg)) as vehicle_bus,
        FakeSlcanAdapter(display) as display_bus,
        tool_bus(cfg) as bus,
    ):
        pub = bus.publisher(keys.tracker_alert("sim-001"), Alert)
        with start_driver(tmp_path, cfg) as drv:
            wait_alive(bus)
            assert display_bus.wait_open(10), drv.log()
            assert vehicle_bus.wait_open(10), drv.log()
            seq = 0
            deadline = time.monotonic() + 10
            while not display_bus.sent and time.monotonic() < deadline:
                pub.put(alert(seq))
                seq += 1
                display_bus.wait_sent(1, 0.3)
            assert display_bus.sent, drv.log()
            sent = display_bus.sent[0]
            assert (sent.arbitration_id, sent.is_extended_id) == (arbitration_id, frame == "j1939")
            d = alert_db().decode_message(0x5F0 if frame == "car" else 0x18FFA0FE, bytes(sent.data))
            assert d["Severity"] == "high" and d["AlertKind"] == "known"
            assert d["DistanceAhead"] == pytest.approx(123.4) and d["LateralOffset"] == pytest.approx(-0.42)
            assert drv.stop() == 0
        assert "O" in display_bus.commands and display_bus.bitrate == 250000
        assert vehicle_bus.sent == [] and "O" not in vehicle_bus.commands  # the vehicle bus stays listen-only
