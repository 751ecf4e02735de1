"""`pothole driver can --name NAME`: vehicle speed (and yaw rate) from the CAN bus; alert frames out.

Reads a python-can bus from ``[can.NAME]`` (socketcan can0 on the vehicle, slcan over a serial port, ...),
opened listen-only by default, decodes it with drivers/can_decode.py and publishes VehicleSpeed on
``keys.vehicle_speed(vehicle, NAME)`` at the bus rate divided by ``decimation``. Frames failing checksum,
length or range are counted in health and dropped; unknown ids are counted, not errors. When
``transmit`` names a display bus, Alerts from the tracker go out on it as the frames of the project's alert
DBC (drivers/can_alert.py); without one nothing is ever sent. A lost adapter or bus-off shows in health and
is retried with backoff. With ``record`` set every received frame goes to a rotating candump log.
"""

from __future__ import annotations

import argparse
import logging
import time
from collections import Counter
from collections.abc import Callable
from typing import Any

import can

from drivers.can_alert import AlertEncoder
from drivers.can_decode import ERROR_KINDS, DbcError, Decoder, Outcome, make_decoder
from drivers.can_record import CandumpRecorder
from edge import keys
from edge.bus import Inbox, Publication, Received
from edge.config import Config
from edge.config.schema import CanConfig
from edge.messages import Alert, Message, VehicleSpeed
from edge.processes import process_name
from edge.runtime import Process, run_process

log = logging.getLogger("drivers.can")

RECV_TIMEOUT_S = 0.1
STATUS_PERIOD_S = 1.0
BACKOFF_START_S = 0.1
CAN_ERR_BUSOFF = 0x40  # SocketCAN error class in an error frame's id (linux/can/error.h)
LOGGED_ERRORS_PER_KIND = 10  # then one line per 1000 of a kind


def open_bus(interface: str, channel: str, bitrate: int, listen_only: bool, slcan_open_delay_s: float) -> can.BusABC:
    """A python-can bus; slcan opens with ``L`` when listen-only (other interfaces: see docs/can.md)."""
    kwargs: dict[str, Any] = {"interface": interface, "channel": channel, "bitrate": bitrate}
    if interface == "slcan":
        kwargs.update(sleep_after_open=slcan_open_delay_s, listen_only=listen_only)
    bus = can.Bus(**kwargs)
    if listen_only and interface != "slcan":
        try:
            bus.state = can.BusState.PASSIVE
        except (NotImplementedError, can.CanError, AttributeError):
            log.info("interface %s cannot be set listen-only by python-can; set it on the link", interface)
    return bus


class Backoff:
    """Retry delays doubling from BACKOFF_START_S up to ``max_s``; reset on success."""

    def __init__(self, max_s: float) -> None:
        self.max_s = max_s
        self.delay = BACKOFF_START_S
        self.next_mono = 0.0

    def due(self) -> bool:
        return time.monotonic() >= self.next_mono

    def failed(self) -> float:
        wait = self.delay
        self.next_mono = time.monotonic() + wait
        self.delay = min(self.delay * 2, self.max_s)
        return wait

    def reset(self) -> None:
        self.delay = BACKOFF_START_S
        self.next_mono = 0.0


class Link:
    """One python-can bus that is (re)opened with backoff; ``on_state`` reports its device state."""

    def __init__(self, what: str, opener: Callable[[], can.BusABC], max_s: float, on_state: Callable[[str], None]):
        self.what = what
        self.opener = opener
        self.backoff = Backoff(max_s)
        self.on_state = on_state
        self.bus: can.BusABC | None = None
        self.failures = 0

    def get(self) -> can.BusABC | None:
        if self.bus is None and self.backoff.due():
            try:
                self.bus = self.opener()
            except (can.CanError, OSError, ValueError) as exc:
                self.failures += 1
                wait = self.backoff.failed()
                self.on_state(f"disconnected: {exc}")
                if self.failures <= 3 or self.failures % 50 == 0:
                    log.warning("%s open failed (try %d, next in %.1f s): %s", self.what, self.failures, wait, exc)
                return None
            self.backoff.reset()
            self.failures = 0
            self.on_state("open")
            log.info("%s open", self.what)
        return self.bus

    def lost(self, why: str) -> None:
        """The bus failed: close it, report, retry after the backoff."""
        log.warning("%s lost: %s", self.what, why)
        self.close()
        self.backoff.failed()
        self.on_state(f"disconnected: {why}")

    def close(self) -> None:
        if self.bus is not None:
            try:
                self.bus.shutdown()
            except (can.CanError, OSError, ValueError) as exc:
                log.debug("%s shutdown: %s", self.what, exc)
            self.bus = None


class CanDriver:
    """The worker: frames in, VehicleSpeed out, Alerts out as frames when a transmit bus is configured."""

    def __init__(self, proc: Process, name: str) -> None:
        self.proc = proc
        self.name = name
        self.cfg: CanConfig = proc.cfg.can[name]
        self.source = proc.name
        self.counts: Counter[str] = Counter()
        self.seq = 0
        self._speeds = 0
        self._yaw: tuple[float, float] | None = None  # (rad/s, monotonic s)
        self._last_status = 0.0
        self._device = {"rx": "n/a", "tx": "n/a"}
        c = self.cfg
        mode = "listen-only" if c.listen_only else "normal"
        self.rx = Link(
            f"can {c.interface} {c.channel} ({mode})",
            lambda: open_bus(c.interface, c.channel, c.bitrate, c.listen_only, c.slcan_open_delay_s),
            c.reconnect_max_s,
            lambda s: self._set_device("rx", s),
        )
        self.tx: Link | None = None
        self.encoder: AlertEncoder | None = None
        if c.transmit is not None:
            t = c.transmit
            self.encoder = AlertEncoder(t.frame, t.j1939_source_address)
            self.tx = Link(
                f"alert bus {t.interface} {t.channel}",
                lambda: open_bus(t.interface, t.channel, t.bitrate, False, c.slcan_open_delay_s),
                c.reconnect_max_s,
                lambda s: self._set_device("tx", s),
            )
        self.recorder = CandumpRecorder(c.record, name, c.channel) if c.record is not None else None

    def _set_device(self, which: str, state: str) -> None:
        self._device[which] = state
        text = self._device["rx"] if self.tx is None else f"rx {self._device['rx']}; tx {self._device['tx']}"
        self.proc.health.set_device(text)

    # ---- the loop -----------------------------------------------------------------------------------------
    def run(self) -> None:
        proc = self.proc
        try:
            decoder = make_decoder(self.cfg)
        except DbcError as exc:
            self._fail_forever("dbc", str(exc))
            return
        bus = proc.require_bus()
        pub = bus.publisher(keys.vehicle_speed(proc.vehicle, self.name), VehicleSpeed, latest=False)
        alerts = bus.inbox() if self.tx is not None else None  # side only: the worker waits on the CAN bus
        if alerts is not None:
            alerts.side(keys.tracker_alert(proc.vehicle), Alert, self._send_alert, depth=1000)
        log.info(
            "can driver protocol=%s dbc=%s interface=%s channel=%s listen_only=%s transmit=%s",
            self.cfg.protocol,
            self.cfg.dbc,
            self.cfg.interface,
            self.cfg.channel,
            self.cfg.listen_only,
            "none" if self.cfg.transmit is None else f"{self.cfg.transmit.channel} ({self.cfg.transmit.frame})",
        )
        try:
            while proc.running:
                proc.progress()
                self._receive(decoder, pub)
                if alerts is not None:
                    self._send_alerts(alerts)
                self._status()
        finally:
            self.rx.close()
            if self.tx is not None:
                self.tx.close()
            if self.recorder is not None:
                self.recorder.close()
            log.info("counts %s", " ".join(f"{k}={v}" for k, v in sorted(self.counts.items())))

    def _fail_forever(self, kind: str, message: str) -> None:
        """A config problem no retry can fix: report it in health until stopped."""
        log.error("%s: %s", kind, message)
        self.proc.health.error(kind, message)
        self.proc.health.set_state("error", message)
        while self.proc.running:
            self.proc.progress()
            self.proc.wait(0.5)

    def _receive(self, decoder: Decoder, pub: Publication[VehicleSpeed]) -> None:
        rx = self.rx.get()
        if rx is None:
            self.proc.wait(min(RECV_TIMEOUT_S, max(0.0, self.rx.backoff.next_mono - time.monotonic())))
            return
        try:
            msg = rx.recv(timeout=RECV_TIMEOUT_S)
        except (can.CanError, OSError, ValueError) as exc:
            self.proc.health.error("device", f"{self.cfg.channel}: {exc}")
            self.rx.lost(str(exc))
            return
        if msg is None:
            return
        recv_mono_ns = time.monotonic_ns()
        if msg.is_error_frame:
            self.counts["error_frame"] += 1
            if msg.arbitration_id & CAN_ERR_BUSOFF:
                self.proc.health.error("bus_off", f"{self.cfg.channel}: bus-off")
                self.rx.lost("bus-off")
                self._set_device("rx", "bus-off (retrying)")
            return
        self.counts["frames"] += 1
        self.proc.health.input("frames")
        if self.recorder is not None:
            try:
                self.recorder.write(msg)
            except OSError as exc:
                self.proc.health.error("record", str(exc))
        out = decoder.decode(msg.arbitration_id, msg.data, msg.is_extended_id)
        self._handle(out, msg, recv_mono_ns, pub)

    def _handle(self, out: Outcome, msg: can.Message, recv_mono_ns: int, pub: Publication[VehicleSpeed]) -> None:
        self.counts[out.kind] += 1
        if out.kind in ERROR_KINDS:
            self.proc.health.error(out.kind, out.detail)
            n = self.counts[out.kind]
            if n <= LOGGED_ERRORS_PER_KIND or n % 1000 == 0:
                log.warning("dropped frame (%s #%d): %s", out.kind, n, out.detail)
            return
        if out.kind == "yaw" and out.yaw_rate_rps is not None:
            self._yaw = (out.yaw_rate_rps, recv_mono_ns / 1e9)
            self.proc.health.input("yaw")
            return
        if out.kind != "speed" or out.speed_mps is None:
            if out.kind != "ignored":
                self.proc.health.input(out.kind)
            return
        self.proc.health.input("speed")
        self._speeds += 1
        if (self._speeds - 1) % self.cfg.decimation:
            return
        yaw = None
        if self._yaw is not None and recv_mono_ns / 1e9 - self._yaw[1] <= self.cfg.yaw_max_age_s:
            yaw = self._yaw[0]
        stamp_ns = int(msg.timestamp * 1e9) if msg.timestamp > 0 else time.time_ns()
        speed = VehicleSpeed(
            stamp_ns=stamp_ns,
            recv_mono_ns=recv_mono_ns,
            seq=self.seq,
            source=self.source,
            clock="host",
            speed_mps=out.speed_mps,
            yaw_rate_rps=yaw,
            signal=out.signal,
        )
        pub.put(speed)
        self.seq += 1
        self.counts["published"] += 1
        self.proc.health.output("speed")

    def _send_alerts(self, alerts: Inbox[Message]) -> None:
        assert self.tx is not None
        self.tx.get()  # kept open (and retried) even while no alert comes, so health shows its state
        alerts.drain()

    def _send_alert(self, item: Received[Alert]) -> None:
        """One Alert from the tracker out as its frame on the transmit bus (counted as dropped when it cannot)."""
        assert self.tx is not None and self.encoder is not None
        frame = self.encoder.encode(item.msg)
        tx = self.tx.get()
        if tx is None:
            self.counts["alert_dropped"] += 1
            self.proc.health.error("transmit", f"alert seq {item.msg.seq} dropped: {self._device['tx']}")
            return
        try:
            tx.send(frame, timeout=0.1)
        except (can.CanError, OSError, ValueError) as exc:
            self.counts["alert_dropped"] += 1
            self.proc.health.error("transmit", f"alert seq {item.msg.seq}: {exc}")
            self.tx.lost(str(exc))
            return
        self.counts["alerts_sent"] += 1
        self.proc.health.output("alert_frames")

    def _status(self) -> None:
        now = time.monotonic()
        if now - self._last_status < STATUS_PERIOD_S:
            return
        self._last_status = now
        c = self.counts
        self.proc.health.set_state(
            "ok" if self.rx.bus is not None else "degraded",
            " ".join(f"{k}={c[k]}" for k in ("frames", "published", "unknown", "checksum", "range", "length")),
        )


def run(cfg: Config, name: str, args: argparse.Namespace) -> int:
    def worker(proc: Process) -> None:
        CanDriver(proc, name).run()

    return run_process(process_name("can", name), cfg, worker, log_level=getattr(args, "log_level", "INFO"))
