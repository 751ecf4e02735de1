"""The real GPS driver process on a real pty, collected over Zenoh: gpsd agreement, corruption, unplug,
echo, SIGTERM, recording, replay."""

from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import time
from pathlib import Path
from typing import Any

import pytest
from datapath import test_data
from harness import collect, make_config, start, tool_bus, wait_for
from test_gps_chk import WEEKS_1024_NS, _iso_ns

from edge import keys
from edge.bus import Received, Subscription
from edge.config import load_config
from edge.messages import Health
from edge.messages.sensors import GnssFix, TimeStatus
from tools.pty_link import PtyLink

pytestmark = pytest.mark.timeout(60)


def _config(tmp_path: Path, **gnss: Any) -> Path:
    def patch(raw: dict[str, Any]) -> None:
        raw["gnss"]["main"]["reconnect_max_s"] = 0.3
        raw["gnss"]["main"].update(gnss)

    return make_config(tmp_path, patch)


class Rig:
    """A config, a pty behind the configured port, the driver process, and bus subscriptions."""

    def __init__(self, tmp_path: Path, **gnss: Any) -> None:
        self.cfgpath = _config(tmp_path, **gnss)
        cfg = load_config(self.cfgpath)
        self.port = Path(cfg.gnss["main"].port)
        self.vehicle = cfg.vehicle.id
        self.link = PtyLink(self.port)
        self.bus = tool_bus(self.cfgpath)
        self.fixes: Subscription[GnssFix] = self.bus.subscribe(
            keys.gnss_fix(self.vehicle, "main"), GnssFix, depth=10_000
        )
        self.times: Subscription[TimeStatus] = self.bus.subscribe(
            keys.gnss_time(self.vehicle, "main"), TimeStatus, depth=10_000
        )
        self.health: Subscription[Health] = self.bus.subscribe(keys.health(self.vehicle, "driver-gps-main"), Health)
        self.proc = start(tmp_path, "gps", "driver", "gps", "--name", "main", "--config", str(self.cfgpath))
        assert wait_for(lambda: "device open" in self.proc.log(), 15), self.proc.log()
        assert collect(self.times, 1, 10), "no TimeStatus from the driver"

    def feed(self, data: bytes, chunk: int = 512, pause_s: float = 0.0) -> None:
        for i in range(0, len(data), chunk):
            self.link.write(data[i : i + chunk])
            if pause_s:
                time.sleep(pause_s)

    def drain_fixes(self, quiet_s: float = 1.0, timeout: float = 20) -> list[GnssFix]:
        out: list[GnssFix] = []
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            got = collect(self.fixes, 100_000, quiet_s)
            if not got:
                break
            out += [r.msg for r in got]
        return out

    def last_health(self, timeout: float = 3.0) -> Health:
        got: list[Received[Health]] = collect(self.health, 1, timeout)
        for r in self.health.drain():
            got.append(r)
        assert got, "no health"
        return got[-1].msg

    def close(self) -> int:
        rc = self.proc.stop()
        self.bus.close()
        self.link.remove()
        return rc


def _gpsd_timed_epochs(chk: Path) -> dict[int, dict[str, Any]]:
    last: dict[int, dict[str, Any]] = {}
    for line in chk.read_text(errors="replace").splitlines():
        if line.startswith("{"):
            rec = json.loads(line)
            if rec.get("class") == "TPV" and "time" in rec:
                last[_iso_ns(rec["time"])] = rec
    return last


@pytest.mark.parametrize("name", ["nl2008u", "triton400", "rst39"])
def test_driver_on_a_pty_agrees_with_gpsd(tmp_path: Path, name: str) -> None:
    data = test_data("nmea", f"{name}.log").read_bytes()
    rig = Rig(tmp_path)
    try:
        rig.feed(data)
        fixes = rig.drain_fixes()
    finally:
        assert rig.close() == 0
    ours: dict[int, GnssFix] = {}
    for f in fixes:
        if f.clock == "gnss":
            key = f.utc_ns + (WEEKS_1024_NS if name == "rst39" else 0)  # gpsd's week-rollover date (README)
            ours[key] = f
    gpsd = _gpsd_timed_epochs(test_data("nmea", f"{name}.log.chk"))
    agree = 0
    bad: list[str] = []
    for t, tpv in gpsd.items():
        f = ours.get(t)
        ok = (
            f is not None
            and f.mode == tpv["mode"]
            and ("lat" not in tpv or abs(tpv["lat"] - (f.lat_deg or 1e9)) <= 1e-7)
            and ("lon" not in tpv or abs(tpv["lon"] - (f.lon_deg or 1e9)) <= 1e-7)
            and ("alt" not in tpv or abs(tpv["alt"] - (f.alt_m or 1e9)) <= 1e-3)
            and ("speed" not in tpv or f.speed_mps is None or abs(tpv["speed"] - f.speed_mps) <= 1.5e-3)
        )
        if ok:
            agree += 1
        else:
            bad.append(f"{tpv.get('time')}: {tpv} vs {f}")
    assert gpsd and agree >= 0.99 * len(gpsd), bad[:3]
    assert all(f.stamp_ns == f.utc_ns for f in fixes if f.clock == "gnss")
    assert all(f.source == "driver-gps-main" for f in fixes)


def _corrupt(lines: list[bytes], rng: random.Random) -> bytes:
    out = bytearray()
    for i, line in enumerate(lines):
        if i % 10 == 9:  # bad checksum on every 10th line
            star = line.rfind(b"*")
            line = line[: star + 1] + (b"00" if line[star + 1 : star + 3] != b"00" else b"11") + line[star + 3 :]
        if i % 17 == 5:
            out += line[: len(line) // 2]  # truncated: runs into the next sentence
            continue
        if i % 23 == 7:
            out += b"\x00" * 64
        if i == 30:
            out += bytes(rng.randrange(256) for _ in range(1024))  # 1 KB binary burst
        out += line
    return bytes(out)


def test_corruption_and_unplug_do_not_stop_clean_fixes(tmp_path: Path) -> None:
    data = test_data("nmea", "nl2008u.log").read_bytes()
    lines = [ln for ln in data.splitlines(keepends=True) if ln.startswith(b"$")]
    rng = random.Random(5)
    rig = Rig(tmp_path)
    try:
        rig.feed(_corrupt(lines, rng))
        first = rig.drain_fixes()
        assert first, "no fixes from the corrupted stream"
        rig.link.remove()  # unplugged mid-stream
        assert wait_for(lambda: rig.last_health().device_state == "down", 10)
        rig.link.restore()
        assert wait_for(lambda: rig.proc.log().count("device open") >= 2, 10), rig.proc.log()
        time.sleep(0.3)
        rig.feed(data)  # the same drive again, clean

        after = rig.drain_fixes()
        health = rig.last_health()
        assert rig.proc.popen.poll() is None
    finally:
        assert rig.close() == 0
    valid_after = [f for f in after if f.valid]
    assert len(valid_after) >= 8, after
    assert [f.utc_ns for f in valid_after] == sorted({f.utc_ns for f in valid_after})  # one per epoch, in order
    for kind in ("nmea_bad_checksum", "nmea_truncated", "nmea_garbage_bytes", "nmea_nul_bytes", "device"):
        assert health.errors.get(kind, 0) > 0, (kind, health.errors)
    assert health.errors["nmea_bad_checksum"] >= len(lines) // 10 - 5


def test_echo_shows_fixes_and_time_status_and_sigterm_is_clean(tmp_path: Path) -> None:
    data = test_data("nmea", "ublox-neo-m9n-nmea.log").read_bytes()
    rig = Rig(tmp_path)
    echo_fix = start(
        tmp_path,
        "echo-fix",
        "echo",
        "gnss/main/fix",
        "--count",
        "5",
        "--timeout",
        "20",
        "--config",
        str(rig.cfgpath),
        stdout=subprocess.PIPE,
    )
    echo_time = start(
        tmp_path,
        "echo-time",
        "echo",
        "gnss/main/time",
        "--count",
        "2",
        "--timeout",
        "20",
        "--config",
        str(rig.cfgpath),
        stdout=subprocess.PIPE,
    )
    try:
        time.sleep(1.5)  # let the echo sessions connect
        rig.feed(data)
        out_fix, _ = echo_fix.popen.communicate(timeout=25)
        out_time, _ = echo_time.popen.communicate(timeout=25)
        rig.proc.popen.send_signal(signal.SIGTERM)
        rc = rig.proc.popen.wait(5)
    finally:
        rig.close()
        echo_fix.stop()
        echo_time.stop()
    fixes = [json.loads(x) for x in out_fix.decode().splitlines()]
    assert len(fixes) == 5 and all(f["type"] == "GnssFix" for f in fixes)
    assert any(f["valid"] and f["quality"] == "dgps" and f["h_acc_m"] is not None for f in fixes), fixes
    statuses = [json.loads(x) for x in out_time.decode().splitlines()]
    assert len(statuses) == 2 and all(s["type"] == "TimeStatus" and s["pps"] == "not_configured" for s in statuses)
    assert rc == 0
    assert "stopped" in rig.proc.log()


def test_recording_holds_the_bytes_read_and_replays(tmp_path: Path) -> None:
    data = test_data("nmea", "triton400.log").read_bytes()
    rec_dir = tmp_path / "rec"
    rig = Rig(tmp_path, record={"dir": str(rec_dir), "max_bytes": 700, "max_files": 100})
    try:
        rig.feed(data, chunk=200, pause_s=0.05)
        first = rig.drain_fixes()
    finally:
        assert rig.close() == 0
    files = sorted(rec_dir.glob("gps-main-*.nmea"))
    assert len(files) >= 2  # rotated
    recorded = b"".join(f.read_bytes() for f in files)
    assert recorded == data

    # the recording back through `pothole replay nmea` into a pty that replay creates
    joined = tmp_path / "joined.nmea"
    joined.write_bytes(recorded)
    (tmp_path / "second").mkdir()
    cfg2 = _config(tmp_path / "second")
    port2 = load_config(cfg2).gnss["main"].port
    bus = tool_bus(cfg2)
    fixes: Subscription[GnssFix] = bus.subscribe(
        keys.gnss_fix(load_config(cfg2).vehicle.id, "main"), GnssFix, depth=1000
    )
    replay = start(
        tmp_path,
        "replay",
        "replay",
        "nmea",
        str(joined),
        "--to",
        port2,
        "--rate",
        "20",
        "--hold-s",
        "2.5",
        stdout=subprocess.PIPE,
    )
    assert replay.popen.stdout is not None
    assert replay.popen.stdout.readline().decode().strip() == port2
    driver = start(tmp_path, "gps2", "driver", "gps", "--name", "main", "--config", str(cfg2))
    try:
        assert replay.popen.wait(30) == 0, replay.log()
        got = collect(fixes, len(first), 5)
    finally:
        assert driver.stop() == 0
        bus.close()
        replay.stop()
    assert [r.msg.utc_ns for r in got] == [f.utc_ns for f in first]
    assert not os.path.lexists(port2)  # replay removed its pty link
