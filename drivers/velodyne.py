"""`pothole driver velodyne --name NAME`: Velodyne UDP data and position packets in, LidarScan / LidarPosition out.

One worker thread waits on both sockets (bounded select), drains what arrived and, per data packet: checks it
(size, block flags; malformed ones are counted and skipped), counts gaps, offers it to the recorder, and feeds
velodyne-decoder's stream decoder; every completed rotation goes out as one LidarScan on
``keys.lidar_scan`` (latest wins). Position packets update the PPS state and the hour of the device clock and
go out as LidarPosition at most once a second. When no data packet comes for ``scan_flush_idle_s``, the partial
rotation held is published. Health carries RealTime in sweeps (``published``: the scans sent, so a consumer's
``received`` can be checked against it). See docs/velodyne.md.
"""

from __future__ import annotations

import argparse
import ipaddress
import logging
import select
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from drivers.pcap_record import PcapRecorder
from drivers.velodyne_decode import (
    DecodedScan,
    GapCounter,
    PacketTail,
    Position,
    ScanAssembler,
    packet_fault,
    parse_position,
    resolve_hour_ns,
)
from drivers.velodyne_models import DATA_PACKET_BYTES, MODEL_OF_PRODUCT_BYTE, PRODUCT_BYTE, ReturnMode
from edge import keys
from edge.bus import Bus
from edge.config import Config
from edge.config.schema import LidarConfig
from edge.health import HealthTracker
from edge.messages import Array, Clock, LidarPosition, LidarScan, RealTime
from edge.processes import process_name
from edge.runtime import Process, run_process

log = logging.getLogger("drivers.velodyne")

SELECT_TIMEOUT_S = 0.2
MAX_BATCH = 512  # datagrams drained per socket before looking at the other one
POSITION_PERIOD_S = 1.0
PPS_STALE_S = 3.0  # a PPS lock older than this (no position packet since) no longer counts
NO_DATA_S = 1.0
BATCH_WAIT_S = 0.002


def open_udp(host: str, port: int, rcvbuf: int) -> socket.socket:
    """A non-blocking UDP socket bound to host:port with a receive buffer of (up to) ``rcvbuf`` bytes."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
    got = s.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF) // 2  # Linux reports twice what it grants
    if got < rcvbuf:
        log.warning(
            "receive buffer port=%d requested=%d granted=%d: raise net.core.rmem_max (see docs/velodyne.md)",
            port,
            rcvbuf,
            got,
        )
    s.bind((host, port))
    s.setblocking(False)
    return s


@dataclass
class Counters:
    data: int = 0
    position: int = 0
    malformed: int = 0
    foreign: int = 0
    scans: int = 0
    scan_packets: int = 0
    scan_gaps: int = 0
    warned: set[str] = field(default_factory=set)


ScanOut = Callable[[LidarScan], None]
PositionOut = Callable[[LidarPosition], None]


def bus_outputs(bus: Bus, name: str) -> tuple[ScanOut, PositionOut]:
    """Where the driver's messages go on the bus: scans latest-wins, positions reliable."""
    scan_pub = bus.publisher(keys.lidar_scan(bus.vehicle, name), LidarScan, latest=True)
    pos_pub = bus.publisher(keys.lidar_position(bus.vehicle, name), LidarPosition, latest=False)
    return scan_pub.put, pos_pub.put


class VelodyneDriver:
    """The driver's state and its packet handlers (sockets are owned by :func:`work`); every completed scan goes
    to ``send_scan`` and every position message to ``send_position``."""

    def __init__(
        self,
        name: str,
        lidar: LidarConfig,
        process: str,
        health: HealthTracker,
        send_scan: ScanOut,
        send_position: PositionOut,
    ) -> None:
        self.name = name
        self.lidar = lidar
        self.process = process
        self.health = health
        self.assembler = ScanAssembler(lidar.model, lidar.cut_angle_deg, lidar.min_range_m, lidar.max_range_m)
        self.gaps = GapCounter(self.assembler.model)
        self.subnet = ipaddress.ip_network(lidar.sensor_subnet, strict=False)
        self._sources: dict[str, bool] = {}
        self.c = Counters()
        self.return_mode: ReturnMode = "strongest"
        self.position: Position | None = None
        self.position_host_ns = 0
        self.rmc: tuple[int, int] | None = None  # (GPRMC UTC ns, host wall ns at receipt)
        self.last_position_pub = 0.0
        self.last_data_mono = 0.0
        self.send_scan = send_scan
        self.send_position = send_position
        self.scan_seq = 0  # consecutive: a gap downstream is a scan lost on the way
        self.pos_seq = 0
        self.lag_max_s = 0.0
        self.recorder = PcapRecorder(lidar.record, process) if lidar.record is not None else None

    # -- data packets -----------------------------------------------------------------------------------
    def _accept_source(self, ip: str) -> bool:
        ok = self._sources.get(ip)
        if ok is None:
            try:
                ok = ipaddress.ip_address(ip) in self.subnet
            except ValueError:
                ok = False
            self._sources[ip] = ok
            if not ok:
                log.warning("packets from %s are outside sensor_subnet %s: ignored", ip, self.subnet)
        return ok

    def _warn_once(self, key: str, msg: str, *args: object) -> None:
        if key not in self.c.warned:
            self.c.warned.add(key)
            log.warning(msg, *args)

    def on_data(self, data: bytes, src: tuple[str, int], wall_s: float, mono_ns: int) -> None:
        if self.recorder is not None:
            self.recorder.offer(wall_s, data, src, (self.lidar.host, self.lidar.data_port))
        if not self._accept_source(src[0]):
            self.c.foreign += 1
            self.health.error("foreign_source", f"data packet from {src[0]} outside {self.subnet}")
            return
        fault = packet_fault(data)
        if fault is not None:
            self.c.malformed += 1
            what = f"{len(data)} bytes (expected {DATA_PACKET_BYTES})" if fault == "size" else "bad block flags"
            self.health.error(f"malformed_{fault}", f"data packet from {src[0]}:{src[1]}: {what}")
            if self.c.malformed <= 5 or self.c.malformed % 1000 == 0:
                log.warning("malformed data packet from %s:%d: %s (skipped, %d so far)", *src, what, self.c.malformed)
            return
        self.c.data += 1
        self.last_data_mono = mono_ns
        tail = PacketTail.parse(data)
        if tail.return_mode is None:
            self._warn_once("mode", "unknown return-mode byte 0x%02x: treated as strongest", data[1204])
        else:
            self.return_mode = tail.return_mode
        if tail.product != PRODUCT_BYTE[self.assembler.model.name]:
            named = MODEL_OF_PRODUCT_BYTE.get(tail.product, f"unknown (0x{tail.product:02x})")
            if f"product{tail.product}" not in self.c.warned:
                self.health.error("model_mismatch", f"config says {self.lidar.model}, packets say {named}")
            self._warn_once(
                f"product{tail.product}",
                "product byte 0x%02x (%s) disagrees with the configured model %s: decoding as %s",
                tail.product,
                named,
                self.lidar.model,
                self.lidar.model,
            )
        if self.gaps.observe(tail):
            self.c.scan_gaps += 1
            self.health.error("gap", f"packets missing before device time {tail.toh_us} us")
        self.c.scan_packets += 1
        scan = self.assembler.feed(wall_s, data, tail.product)
        if scan is not None:
            self.publish_scan(scan, mono_ns, carry=1)

    def flush_if_idle(self, mono_ns: int) -> None:
        if self.assembler.pending and mono_ns - self.last_data_mono > self.lidar.scan_flush_idle_s * 1e9:
            scan = self.assembler.flush()
            if scan is not None:
                self.publish_scan(scan, mono_ns, carry=0)
            self.c.scan_packets = 0

    def _pps_locked(self, wall_ns: int) -> bool:
        p = self.position
        return p is not None and p.pps == "locked" and wall_ns - self.position_host_ns < PPS_STALE_S * 1e9

    def stamp(self, scan: DecodedScan) -> tuple[int, Clock]:
        """UTC ns of the scan's first packet and which clock it came from."""
        host_ns = round(scan.host_s * 1e9)
        if not self._pps_locked(time.time_ns()):
            return host_ns, "host"
        ref = host_ns if self.rmc is None else self.rmc[0] + (host_ns - self.rmc[1])
        return resolve_hour_ns(scan.device_toh_us, ref), "pps"

    def publish_scan(self, scan: DecodedScan, mono_ns: int, carry: int) -> None:
        stamp_ns, clock = self.stamp(scan)
        msg = LidarScan(
            stamp_ns=stamp_ns,
            recv_mono_ns=mono_ns,
            seq=self.scan_seq,
            source=self.process,
            clock=clock,
            model=self.lidar.model,
            return_mode=self.return_mode,
            xyz=Array.from_numpy(scan.xyz),
            t_offset_s=Array.from_numpy(scan.t_offset_s),
            ring=Array.from_numpy(scan.ring),
            intensity=Array.from_numpy(scan.intensity),
            return_type=Array.from_numpy(scan.return_type),
            packets=self.c.scan_packets,
            gaps=self.c.scan_gaps,
            device_time_us=scan.device_toh_us,
        )
        self.scan_seq += 1
        self.c.scans += 1
        self.c.scan_packets = carry  # the packet that completed this rotation also starts the next
        self.c.scan_gaps = 0
        self.send_scan(msg)
        self.health.output("scans")
        # what its consumers should have received: fusion's `received` is checked against `published` (scans go
        # latest-wins, and a scan lost on the way shows only as a gap in `seq`)
        lag_s = max(0.0, time.time() - scan.host_s)  # the rotation's first packet to its publication
        self.lag_max_s = max(self.lag_max_s, lag_s)
        self.health.set_realtime(
            RealTime(
                unit="sweeps",
                received=self.c.scans,
                processed=self.c.scans,
                published=self.scan_seq,
                lag_s=round(lag_s, 3),
                lag_max_s=round(self.lag_max_s, 3),
            )
        )

    # -- position packets --------------------------------------------------------------------------------
    def on_position(self, data: bytes, src: tuple[str, int], wall_s: float, mono_ns: int) -> None:
        if self.recorder is not None:
            self.recorder.offer(wall_s, data, src, (self.lidar.host, self.lidar.position_port))
        if not self._accept_source(src[0]):
            self.c.foreign += 1
            return
        try:
            pos = parse_position(data)
        except ValueError as exc:
            self.c.malformed += 1
            self.health.error("malformed_position", f"from {src[0]}:{src[1]}: {exc}")
            return
        self.c.position += 1
        wall_ns = round(wall_s * 1e9)
        if self.position is None or pos.pps != self.position.pps:
            log.info("PPS %s (position packets from %s)", pos.pps, src[0])
        self.position, self.position_host_ns = pos, wall_ns
        if pos.utc_ns is not None:
            self.rmc = (pos.utc_ns, wall_ns)
        if wall_s - self.last_position_pub >= POSITION_PERIOD_S:
            self.last_position_pub = wall_s
            msg = LidarPosition(
                stamp_ns=pos.utc_ns if pos.utc_ns is not None else wall_ns,
                recv_mono_ns=mono_ns,
                seq=self.pos_seq,
                source=self.process,
                clock="gnss" if pos.utc_ns is not None else "host",
                pps=pos.pps,  # type: ignore[arg-type]
                nmea=pos.nmea,
                device_time_us=pos.toh_us,
            )
            self.pos_seq += 1
            self.send_position(msg)
            self.health.output("positions")

    def close(self) -> None:
        if self.recorder is not None:
            self.recorder.close()
            if self.recorder.dropped:
                log.warning("recording dropped %d packets (queue full)", self.recorder.dropped)


def drain(sock: socket.socket, handler: object, health: HealthTracker, kind: str) -> int:
    """Receive up to MAX_BATCH datagrams from ``sock`` and hand each to ``handler``; how many came."""
    n = 0
    recv = sock.recvfrom
    handle = handler  # a bound method: (data, src, wall_s, mono_ns) -> None
    while n < MAX_BATCH:
        try:
            data, src = recv(2048)
        except BlockingIOError:
            break
        handle(data, src, time.time(), time.monotonic_ns())  # type: ignore[operator]
        n += 1
    if n:
        health.input(kind, n)
    return n


def receive_once(drv: VelodyneDriver, data_sock: socket.socket, pos_sock: socket.socket, health: HealthTracker) -> None:
    """One turn of the receive loop: wait (bounded) for datagrams, drain both sockets, flush an idle scan.

    After a partial drain it sleeps BATCH_WAIT_S so that the next turn finds several packets at once: one
    select and wake-up per few packets instead of per packet (the kernel buffer holds them meanwhile).
    """
    ready, _, _ = select.select([data_sock, pos_sock], [], [], SELECT_TIMEOUT_S)
    n = 0
    if data_sock in ready:
        n = drain(data_sock, drv.on_data, health, "data_packets")
    if pos_sock in ready:
        drain(pos_sock, drv.on_position, health, "position_packets")
    drv.flush_if_idle(time.monotonic_ns())
    if 0 < n < MAX_BATCH:
        time.sleep(BATCH_WAIT_S)


def work(proc: Process, name: str, lidar: LidarConfig) -> None:
    drv = VelodyneDriver(name, lidar, proc.name, proc.health, *bus_outputs(proc.require_bus(), name))
    try:
        data_sock = open_udp(lidar.host, lidar.data_port, lidar.rcvbuf_bytes)
        pos_sock = open_udp(lidar.host, lidar.position_port, max(lidar.rcvbuf_bytes // 16, 65536))
    except OSError as exc:
        proc.health.set_device("error")
        proc.health.set_state("error", f"cannot bind {lidar.host}:{lidar.data_port}/{lidar.position_port}: {exc}")
        log.error("cannot bind %s ports %d/%d: %s", lidar.host, lidar.data_port, lidar.position_port, exc)
        drv.close()
        raise
    log.info(
        "listening host=%s data_port=%d position_port=%d model=%s cut_angle=%.1f record=%s",
        lidar.host,
        lidar.data_port,
        lidar.position_port,
        lidar.model,
        lidar.cut_angle_deg,
        lidar.record.dir if lidar.record else "off",
    )
    try:
        while proc.running:
            proc.progress()
            receive_once(drv, data_sock, pos_sock, proc.health)
            now = time.monotonic_ns()
            proc.health.set_device("receiving" if now - drv.last_data_mono < NO_DATA_S * 1e9 else "no data")
    finally:
        data_sock.close()
        pos_sock.close()
        drv.close()
        log.info(
            "stopped data=%d position=%d malformed=%d gaps=%d missing=%d scans=%d",
            drv.c.data,
            drv.c.position,
            drv.c.malformed,
            drv.gaps.gaps,
            drv.gaps.missing,
            drv.c.scans,
        )


def run(cfg: Config, name: str, args: argparse.Namespace) -> int:
    lidar = cfg.lidar[name]
    return run_process(
        process_name("velodyne", name),
        cfg,
        lambda proc: work(proc, name, lidar),
        log_level=getattr(args, "log_level", "INFO"),
    )
