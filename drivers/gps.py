"""`pothole driver gps --name NAME`: NMEA 0183 from a serial port (or gpsd) to GnssFix and TimeStatus.

Reads the configured port (any pyserial URL, reopened by path when the device goes and comes back; or
gpsd://host:port), frames and checks the sentences, merges each epoch as gpsd does, and publishes one
GnssFix per epoch on keys.gnss_fix and a TimeStatus (host-to-GNSS offset, jitter, PPS state) on
keys.gnss_time after each timed epoch and at least once a second. With ``record`` set, every byte read
is written to rotating raw files that `pothole replay nmea` plays back.
"""

from __future__ import annotations

import argparse
import logging
import time

from drivers.gnss_time import ClockTracker, PpsMonitor
from drivers.gpsd_client import GpsdSource
from drivers.nmea_epoch import Epoch
from drivers.nmea_record import RawRecorder
from drivers.nmea_stream import NmeaStream
from drivers.serial_source import SerialSource
from edge import keys
from edge.bus import Publication
from edge.config import Config
from edge.config.schema import GnssConfig
from edge.messages.sensors import GnssFix, TimeStatus
from edge.processes import process_name
from edge.runtime import Process, run_process

log = logging.getLogger("drivers.gps")

EPOCH_IDLE_S = 0.2  # the line quiet this long after data: the epoch is complete
TIME_STATUS_PERIOD_S = 1.0


def fix_message(epoch: Epoch, seq: int, source: str, now_wall_ns: int) -> GnssFix:
    timed = epoch.utc_ns is not None
    return GnssFix(
        stamp_ns=epoch.utc_ns if epoch.utc_ns is not None else now_wall_ns,
        recv_mono_ns=epoch.last_recv_mono_ns or time.monotonic_ns(),
        seq=seq,
        source=source,
        clock="gnss" if timed else "host",
        utc_ns=epoch.utc_ns or 0,
        valid=epoch.valid,
        mode=epoch.mode,
        quality=epoch.quality,
        lat_deg=epoch.lat_deg,
        lon_deg=epoch.lon_deg,
        alt_m=epoch.alt_m,
        speed_mps=epoch.speed_mps,
        course_deg=epoch.course_deg,
        hdop=epoch.hdop,
        satellites=epoch.satellites,
        h_acc_m=epoch.h_acc_m,
    )


class GpsPublisher:
    """Epochs out as GnssFix, clock state as TimeStatus, counts into health."""

    def __init__(self, proc: Process, name: str, g: GnssConfig) -> None:
        bus = proc.require_bus()
        self.proc = proc
        self.fix_pub: Publication[GnssFix] = bus.publisher(keys.gnss_fix(proc.vehicle, name), GnssFix)
        self.time_pub: Publication[TimeStatus] = bus.publisher(keys.gnss_time(proc.vehicle, name), TimeStatus)
        self.clock = ClockTracker()
        self.pps = PpsMonitor(g.pps)
        self.seq = 0
        self.time_seq = 0
        self.last_time_pub = 0.0

    def epoch(self, epoch: Epoch) -> None:
        now_wall = time.time_ns()
        msg = fix_message(epoch, self.seq, self.proc.name, now_wall)
        self.fix_pub.put(msg)
        self.seq += 1
        self.proc.health.output("fix")
        if epoch.utc_ns is not None and epoch.time_recv_wall_ns:
            self.clock.update(epoch.time_recv_wall_ns, epoch.utc_ns)
            self.time_status()

    def time_status(self) -> None:
        pps = self.pps.state()
        self.time_pub.put(
            TimeStatus(
                stamp_ns=time.time_ns(),
                recv_mono_ns=time.monotonic_ns(),
                seq=self.time_seq,
                source=self.proc.name,
                clock="host",
                offset_ns=self.clock.offset_ns,
                jitter_ns=self.clock.jitter_ns,
                pps=pps,
                synced=self.clock.synced,
            )
        )
        self.time_seq += 1
        self.last_time_pub = time.monotonic()
        self.proc.health.output("time")

    def tick(self) -> None:
        if time.monotonic() - self.last_time_pub >= TIME_STATUS_PERIOD_S:
            self.time_status()


def _report_counts(proc: Process, stream: NmeaStream, seen: dict[str, int]) -> None:
    """Add the stream's new discards to health.errors (by reason)."""
    for kind, total in stream.discarded().items():
        new = total - seen.get(kind, 0)
        if new > 0:
            proc.health.error(f"nmea_{kind}", stream.last_error or kind, new)
            seen[kind] = total


def serial_loop(proc: Process, name: str, g: GnssConfig, out: GpsPublisher) -> None:
    source = SerialSource(g.port, g.baudrate, reconnect_max_s=g.reconnect_max_s)
    stream = NmeaStream(require_checksum=g.require_checksum)
    recorder = RawRecorder(g.record, name) if g.record is not None else None
    seen: dict[str, int] = {}
    last_data = 0.0
    was_open = False
    failures = 0
    try:
        while proc.running:
            proc.progress()
            data = source.read()
            if source.failures != failures:
                proc.health.error("device", source.last_error, source.failures - failures)
                failures = source.failures
            if source.state != "open" and was_open:
                stream.reset_line()
            was_open = source.state == "open"
            proc.health.set_device(source.state)
            if data:
                mono, wall = time.monotonic_ns(), time.time_ns()
                last_data = time.monotonic()
                proc.health.input("bytes", len(data))
                if recorder is not None:
                    recorder.write(data)
                before = stream.accepted
                for epoch in stream.feed(data, mono, wall):
                    out.epoch(epoch)
                if stream.accepted > before:
                    proc.health.input("sentences", stream.accepted - before)
                _report_counts(proc, stream, seen)
            elif last_data and time.monotonic() - last_data > EPOCH_IDLE_S:
                last_data = 0.0
                closing = stream.flush()
                if closing is not None:
                    out.epoch(closing)
            out.tick()
    finally:
        source.close()
        if recorder is not None:
            recorder.close()


def gpsd_loop(proc: Process, g: GnssConfig, out: GpsPublisher) -> None:
    source = GpsdSource(g.port, reconnect_max_s=g.reconnect_max_s)
    failures = 0
    try:
        while proc.running:
            proc.progress()
            for epoch in source.poll():
                proc.health.input("tpv")
                out.epoch(epoch)
            if source.failures != failures:
                proc.health.error("device", source.last_error, source.failures - failures)
                failures = source.failures
            if source.bad_records:
                proc.health.error("gpsd_record", source.last_error, source.bad_records)
                source.bad_records = 0
            proc.health.set_device(source.state)
            out.tick()
    finally:
        source.close()


def run(cfg: Config, name: str, args: argparse.Namespace) -> int:
    g = cfg.gnss[name]

    def worker(proc: Process) -> None:
        out = GpsPublisher(proc, name, g)
        log.info("start port=%s baud=%d pps=%s record=%s", g.port, g.baudrate, g.pps or "-", bool(g.record))
        if g.port.startswith("gpsd://"):
            gpsd_loop(proc, g, out)
        else:
            serial_loop(proc, name, g, out)

    return run_process(process_name("gps", name), cfg, worker, log_level=getattr(args, "log_level", "INFO"))
