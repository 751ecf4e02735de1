"""The GPS driver reading gpsd's JSON socket (gpsd://host:port) from a real TCP server replaying a .chk."""

from __future__ import annotations

import socket
import threading
from pathlib import Path
from typing import Any

import pytest
from datapath import test_data
from harness import collect, make_config, start, tool_bus

from edge import keys
from edge.config import load_config
from edge.messages.sensors import GnssFix, TimeStatus

pytestmark = pytest.mark.timeout(40)


def _serve(server: socket.socket, payload: bytes, got_watch: list[bytes], go: threading.Event) -> None:
    conn, _ = server.accept()
    with conn:
        conn.sendall(b'{"class":"VERSION","release":"3.25"}\n')
        got_watch.append(conn.recv(1024))
        go.wait(15)
        conn.sendall(b"not json at all\n")
        conn.sendall(payload)
        conn.recv(1)  # hold the connection until the driver goes


def test_driver_reads_gpsd_tpv(tmp_path: Path) -> None:
    chk = test_data("nmea", "nl2008u.log.chk").read_bytes()
    json_lines = b"".join(ln + b"\n" for ln in chk.splitlines() if ln.startswith(b"{"))
    server = socket.create_server(("127.0.0.1", 0))
    port = server.getsockname()[1]
    watch: list[bytes] = []
    go = threading.Event()
    threading.Thread(target=_serve, args=(server, json_lines, watch, go), daemon=True).start()

    def patch(raw: dict[str, Any]) -> None:
        raw["gnss"]["main"]["port"] = f"gpsd://127.0.0.1:{port}"

    cfgpath = make_config(tmp_path, patch)
    bus = tool_bus(cfgpath)
    vehicle = load_config(cfgpath).vehicle.id
    sub = bus.subscribe(keys.gnss_fix(vehicle, "main"), GnssFix, depth=1000)
    times = bus.subscribe(keys.gnss_time(vehicle, "main"), TimeStatus, depth=100)
    proc = start(tmp_path, "gps", "driver", "gps", "--name", "main", "--config", str(cfgpath))
    try:
        assert collect(times, 1, 10), proc.log()  # the driver is on the bus
        go.set()
        got = collect(sub, 9, 15)
    finally:
        rc = proc.stop()
        bus.close()
        server.close()
    assert rc == 0
    assert watch and watch[0].startswith(b"?WATCH=")
    fixes = [r.msg for r in got]
    assert len(fixes) == 9  # nl2008u: 9 epochs in gpsd's output
    assert fixes[0].lat_deg == pytest.approx(48.217558333) and fixes[-1].mode == 3
    assert len({f.utc_ns for f in fixes}) == 9 and all(f.clock == "gnss" for f in fixes)
