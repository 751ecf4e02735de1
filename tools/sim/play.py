"""`pothole sim play DIR`: the one clock of a simulated drive, emitting into the real interfaces.

At play start (wall time W, half a second ahead) every device time is moved by W - start_utc: LiDAR packet
timestamps (us past the hour) and the GPRMC of position packets, NMEA UTC times and dates, and the camera's
stamps (the camera driver gets ``--epoch-ns W``). Then, paced by the drive's own times divided by --rate:
Velodyne packets go by UDP to the configured host and data/position ports, NMEA into a pseudo-terminal linked
at GnssConfig.port, CAN frames through a fake slcan adapter on a pseudo-terminal linked at CanConfig.channel
(tools/slcan_adapter.py), and the camera driver plays the video, linked at CameraConfig.source (confined to
--driver-cpus when given: it is a vehicle process, `pothole eval --cpus`).
With --rate other than 1 only the pacing changes (device times keep their real spacing).
"""

from __future__ import annotations

import contextlib
import datetime as dt
import heapq
import json
import logging
import os
import signal
import socket
import struct
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from types import FrameType
from typing import cast

import can

from drivers.camera_stamps import sidecar_path
from edge.config.schema import Config
from tools.sim.cpu_limit import confine
from tools.sim.gnss import rebase_line
from tools.sim.pcap import read_udp
from tools.slcan_adapter import FakeSlcanAdapter, PtyLink

log = logging.getLogger("tools.sim.play")
HOUR_US = 3_600_000_000
LEAD_S = 0.5
DEVICE_WAIT_S = 10.0
GPS_SETTLE_S = 1.0


def rebase_data_packet(p: bytes, offset_us: int) -> bytes:
    (stamp,) = struct.unpack_from("<I", p, 1200)
    return p[:1200] + struct.pack("<I", (stamp + offset_us) % HOUR_US) + p[1204:]


def rebase_position_packet(p: bytes, offset_us: int) -> bytes:
    buf = bytearray(p)
    (stamp,) = struct.unpack_from("<I", buf, 198)
    struct.pack_into("<I", buf, 198, (stamp + offset_us) % HOUR_US)
    end = buf.find(b"\r\n", 206)
    if end > 0:
        line = rebase_line(buf[206:end].decode("ascii"), dt.timedelta(microseconds=offset_us))
        new = line.encode("ascii")
        buf[206:278] = b"\x00" * 72
        buf[206 : 206 + len(new)] = new
    return bytes(buf)


def _nmea_epochs(text: str, start: dt.datetime) -> Iterator[tuple[float, str]]:
    """(t after the drive start, line) of each sentence, timed by its epoch's UTC."""
    t = 0.0
    for line in text.splitlines():
        if not line:
            continue
        f = line.split(",")
        if f[0][3:] in ("RMC", "GGA", "GST") and f[1]:
            hms = dt.datetime.strptime(f[1], "%H%M%S.%f")
            cur = start.replace(hour=hms.hour, minute=hms.minute, second=hms.second, microsecond=hms.microsecond)
            t = (cur - start).total_seconds() % 86400.0
        yield t, line


def _can_frames(path: Path, start_s: float) -> Iterator[tuple[float, can.Message]]:
    for line in path.read_text().splitlines():
        ts, _, frame = line.split()
        ident, data = frame.split("#")
        msg = can.Message(arbitration_id=int(ident, 16), is_extended_id=len(ident) > 3, data=bytes.fromhex(data))
        yield float(ts[1:-1]) - start_s, msg


def _wait_for_devices(adapter: FakeSlcanAdapter | None, gps_link: PtyLink | None, wait_s: float) -> None:
    """Give the drivers time to open the ptys just created, so the drive does not start before they listen.

    The fake CAN adapter knows when python-can opened its channel; a pty does not tell when its slave side is
    opened, so the GPS gets a fixed settle time (drivers retry an absent device within their reconnect_max_s).
    """
    t0 = time.monotonic()
    if adapter is not None:
        while not adapter.is_open and time.monotonic() - t0 < wait_s:
            time.sleep(0.02)
        if not adapter.is_open and wait_s > 0:
            log.warning("the CAN channel was not opened within %.1f s; playing anyway", wait_s)
    if gps_link is not None:
        time.sleep(max(0.0, GPS_SETTLE_S - (time.monotonic() - t0)))


def play(
    cfg: Config,
    drive: Path,
    rate: float = 1.0,
    camera: bool = True,
    ready_file: str | None = None,
    config_path: str | None = None,
    device_wait_s: float = DEVICE_WAIT_S,
    driver_cpus: frozenset[int] | None = None,
) -> int:
    """Play ``drive``; ``driver_cpus`` confines the camera driver it starts (a vehicle process) to those CPUs."""
    try:
        manifest = json.loads((drive / "drive.json").read_text())
    except (OSError, json.JSONDecodeError) as e:
        log.error("%s: not a rendered drive (drive.json: %s)", drive, e)
        return 2
    if rate <= 0:
        log.error("--rate must be > 0")
        return 2
    files = manifest["files"]
    start_ns = int(manifest["start_ns"])
    start = dt.datetime.fromtimestamp(start_ns / 1e9, dt.UTC)
    stop = False

    def on_signal(_s: int, _f: FrameType | None) -> None:
        nonlocal stop
        stop = True

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    streams: list[Iterator[tuple[float, str, object]]] = []
    cleanup: list[object] = []
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    lidar = next(iter(cfg.lidar.values()), None)
    if "lidar" in files and lidar is not None:
        pk = read_udp(drive / files["lidar"])
        base = start_ns / 1e9
        streams.append(((ts - base, "udp", (port, payload)) for ts, port, payload in pk))
    gnss_cfg = next(iter(cfg.gnss.values()), None)
    gps_link: PtyLink | None = None
    if "gnss" in files and gnss_cfg is not None:
        gps_link = PtyLink(gnss_cfg.port)
        cleanup.append(gps_link)
        text = (drive / files["gnss"]).read_text(encoding="ascii")
        streams.append(((t, "nmea", line) for t, line in _nmea_epochs(text, start)))
    can_cfg = next(iter(cfg.can.values()), None)
    adapter: FakeSlcanAdapter | None = None
    if "can" in files and can_cfg is not None:
        adapter = FakeSlcanAdapter(can_cfg.channel)
        cleanup.append(adapter)
        streams.append(((t, "can", m) for t, m in _can_frames(drive / files["can"], start_ns / 1e9)))
    _wait_for_devices(adapter, gps_link, device_wait_s)
    wall0 = time.time() + LEAD_S
    offset_us = round(wall0 * 1e6) - start_ns // 1000
    offset = dt.timedelta(microseconds=offset_us)
    cam_proc: subprocess.Popen[bytes] | None = None
    cam_items = list(cfg.camera.items())
    if camera and "camera" in files and cam_items:
        name, cam = cam_items[0]
        src = Path(cam.source)
        src.parent.mkdir(parents=True, exist_ok=True)
        for link, target in ((src, drive / files["camera"]), (sidecar_path(src), drive / files["camera_stamps"])):
            with contextlib.suppress(FileNotFoundError):
                link.unlink()
            os.symlink(target.resolve(), link)
        cmd = [sys.executable, "-m", "edge", "driver", "camera", "--name", name, "--epoch-ns", str(int(wall0 * 1e9))]
        if config_path:
            cmd += ["--config", config_path]
        cam_proc = subprocess.Popen(  # stdout is data
            cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, preexec_fn=confine(driver_cpus)
        )
    if ready_file:
        Path(ready_file).touch()
    log.info(
        "playing %s (%.1f s at rate %g), device times rebased by %+.3f s",
        drive,
        manifest["duration_s"],
        rate,
        offset_us / 1e6,
    )
    sent = {"udp": 0, "nmea": 0, "can": 0}
    pending_can: list[can.Message] = []
    try:
        for t, kind, item in heapq.merge(*streams, key=lambda e: e[0]):
            if stop:
                break
            due = wall0 + t / rate
            delay = due - time.time()
            if delay > 0.002:
                time.sleep(delay)
            if kind == "udp" and lidar is not None:
                port, payload = cast(tuple[int, bytes], item)
                if port == 2368:
                    data = rebase_data_packet(payload, offset_us)
                    sock.sendto(data, (lidar.host, lidar.data_port))
                else:
                    sock.sendto(rebase_position_packet(payload, offset_us), (lidar.host, lidar.position_port))
            elif kind == "nmea" and gps_link is not None:
                with contextlib.suppress(BlockingIOError, OSError):
                    os.write(gps_link.master_fd, rebase_line(str(item), offset).encode("ascii"))
            elif kind == "can" and adapter is not None:
                pending_can.append(item)  # type: ignore[arg-type]
                if adapter.is_open:
                    adapter.inject_many(pending_can)
                    pending_can.clear()
                elif len(pending_can) > 1000:
                    pending_can = pending_can[-1000:]
            sent[kind] += 1
    finally:
        sock.close()
        if cam_proc is not None:
            with contextlib.suppress(subprocess.TimeoutExpired):
                cam_proc.wait(timeout=max(0.0, wall0 + manifest["duration_s"] / rate + 1.0 - time.time()))
            if cam_proc.poll() is None:
                cam_proc.terminate()
                cam_proc.wait(timeout=10)
        for c in cleanup:
            c.close()  # type: ignore[attr-defined]
    log.info("played: %d UDP packets, %d NMEA sentences, %d CAN frames", sent["udp"], sent["nmea"], sent["can"])
    print(json.dumps({"drive": str(drive), "wall_start_s": wall0, "sent": sent}))
    return 0
