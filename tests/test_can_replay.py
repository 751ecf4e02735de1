"""`pothole replay can` of the real J1939 logs over the fake slcan adapter into the driver; recording."""

from __future__ import annotations

import subprocess
from pathlib import Path

import can
from can_helpers import can_config, channel_of, start_driver, tool_bus, wait_alive
from datapath import test_data
from harness import collect, start

from drivers.can_decode import CCVS1_PGN, j1939_pgn
from edge import keys
from edge.messages import VehicleSpeed

FCBF = "css_j1939_FCBF0606_00000001-60B621D9.converted.log"
IDLE = "css_j1939_11111111_00000012_00000001.converted.log"


def replay(tmp_path: Path, log: Path, channel: Path, *extra: str) -> subprocess.CompletedProcess[str]:
    proc = start(
        tmp_path,
        "replay",
        "replay",
        "can",
        str(log),
        "--interface",
        "slcan",
        "--channel",
        str(channel),
        "--linger-s",
        "0.5",
        *extra,
        stdout=subprocess.PIPE,
    )
    out, _ = proc.popen.communicate(timeout=60)
    proc.stop()
    return subprocess.CompletedProcess(proc.popen.args, proc.popen.returncode, out.decode(), proc.log())


def test_parked_truck_log_replayed_gives_ccvs1_speed_zero(tmp_path: Path) -> None:
    log = test_data("can", FCBF)
    cfg = can_config(tmp_path, protocol="j1939", dbc="builtin:j1939", j1939_source_address=0x47)
    with tool_bus(cfg) as bus:
        speeds = bus.subscribe(keys.vehicle_speed("sim-001", "vehicle"), VehicleSpeed)
        with start_driver(tmp_path, cfg) as drv:
            wait_alive(bus)
            done = replay(tmp_path, log, channel_of(cfg), "--rate", "200")
            assert done.returncode == 0, done.stderr
            assert done.stdout.strip() == str(channel_of(cfg))
            assert "replayed frames=1815" in done.stderr
            got = collect(speeds, 185, timeout=1.5)  # the replay has ended: all are in flight
            assert drv.stop() == 0
    assert len(got) == 184  # every CCVS1 frame of SA 0x47 in the log, none lost
    assert {r.msg.speed_mps for r in got} == {0.0}
    assert {r.msg.signal for r in got} == {"CCVS1.WheelBasedVehicleSpeed"}


def test_idling_truck_log_priority_3_and_rotating_candump_recording(tmp_path: Path) -> None:
    log = test_data("can", IDLE)
    limit = 4000
    sent = [m for m in can.LogReader(str(log)) if m.channel == "can1"][:limit]
    ccvs1 = sum(1 for m in sent if j1939_pgn(m.arbitration_id) == CCVS1_PGN and m.arbitration_id & 0xFF == 0)
    assert ccvs1 > 50 and all(m.arbitration_id >> 26 == 3 for m in sent if j1939_pgn(m.arbitration_id) == CCVS1_PGN)
    rec = tmp_path / "rec"
    cfg = can_config(
        tmp_path,
        protocol="j1939",
        dbc="builtin:j1939",
        j1939_source_address=0x00,
        record={"dir": str(rec), "max_bytes": 40_000, "max_files": 3},
    )
    with tool_bus(cfg) as bus:
        speeds = bus.subscribe(keys.vehicle_speed("sim-001", "vehicle"), VehicleSpeed)
        with start_driver(tmp_path, cfg) as drv:
            wait_alive(bus)
            done = replay(
                tmp_path, log, channel_of(cfg), "--rate", "20", "--log-channel", "can1", "--limit", str(limit)
            )
            assert done.returncode == 0, done.stderr
            got = collect(speeds, ccvs1 + 1, timeout=1.5)
            assert drv.stop() == 0, drv.log()
    assert len(got) == ccvs1 and {r.msg.speed_mps for r in got} == {0.0}
    files = sorted(rec.glob("can-vehicle-*.log"))
    assert len(files) == 3  # rotated at 40 kB, the oldest deleted beyond 3 files
    recorded = [m for f in files for m in can.LogReader(str(f))]
    assert 0 < len(recorded) < limit
    tail = sent[-len(recorded) :]
    assert [(m.arbitration_id, m.is_extended_id, bytes(m.data)) for m in recorded] == [
        (m.arbitration_id, m.is_extended_id, bytes(m.data)) for m in tail
    ]
