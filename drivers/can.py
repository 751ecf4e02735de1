"""`pothole driver can --name NAME`: vehicle speed (and yaw rate) from the CAN bus; alert frames out.

Reads a python-can bus from ``[can.NAME]`` (socketcan can0 on the vehicle, slcan over a serial port, ...),
opened listen-only by default, decodes it with drivers/can_decode.py and publishes VehicleSpeed on
``keys.vehicle_speed(vehicle, NAME)`` at the bus rate divided by ``decimation``. Frames failing checksum,
length or range are counted in health and dropped; unknown ids are counted, not errors. When
``transmit`` names a display bus, Alerts from the tracker go out on it as the frames of the project's alert
DBC (drivers/can_alert.py); without one nothing is ever sent. A lost adapter or bus-off shows in health and
is retried with backoff. With ``record`` set every received frame goes to a rotating candump log.

Throughput (a loaded 500 kbit/s bus carries 3-4k frames/s): only the configured messages get through to the
decoder. slcan is read in bulk by drivers/can_slcan.py, which drops the other ids before it parses them;
interfaces that filter natively (socketcan: in the kernel) get the decoder's ``can_filters``; on the others a
dict lookup by id comes before anything else. Frames are handled in batches; counters reach health (and
``RealTime``, unit ``can_frames``) every ``HEALTH_FLUSH_S``, never per frame. Recording needs every frame, so
with ``record`` set nothing is filtered at the interface.
"""

from __future__ import annotations

import argparse
import logging
import time
from collections import Counter
from collections.abc import Callable
from typing import Any

import can
from can.typechecking import CanFilter

from drivers.can_alert import AlertEncoder
from drivers.can_decode import ERROR_KINDS, DbcError, Decoder, Handler, Outcome, make_decoder
from drivers.can_record import CandumpRecorder
from drivers.can_slcan import BulkSlcanBus
from edge import keys
from edge.bus import Inbox, Publication, Received
from edge.config import Config
from edge.config.schema import CanConfig
from edge.messages import Alert, Message, RealTime, VehicleSpeed
from edge.processes import process_name
from edge.runtime import Process, run_process

log = logging.getLogger("drivers.can")

RECV_TIMEOUT_S = 0.1
STATUS_PERIOD_S = 1.0
HEALTH_FLUSH_S = 0.25  # counters reach health (rates, errors, RealTime) this often, not per frame
BATCH_FRAMES = 1000  # frames handled between two turns of the loop (progress, alerts, health)
# after a small batch (it emptied the interface's buffer) frames gather this long before the next read: a loaded
# bus wakes the driver ~250 times a second instead of once per frame (the kernel's buffer holds far more); a
# batch of COALESCE_BELOW frames or more reads on at once (no cap on the rate)
RECV_COALESCE_S = 0.004
COALESCE_BELOW = 64
BACKOFF_START_S = 0.1
CAN_ERR_CRTL = 0x04  # SocketCAN error classes in an error frame's id, and data[1] bits (linux/can/error.h)
CAN_ERR_BUSOFF = 0x40
CAN_ERR_CRTL_RX_OVERFLOW = 0x01
LOGGED_ERRORS_PER_KIND = 10  # then one line per 1000 of a kind
EXTENDED_KEY = 1 << 29  # an extended id's key in the route table (standard ids are below 2**11)
MAX_ROUTES = 4096  # ids whose handler is kept (a vehicle bus carries a few hundred); the rest are looked up
INPUT_KINDS = ("frames", "speed", "yaw", "unknown", "not_available", "other_source")
_UNSEEN: Any = object()


def filters_natively(bus: can.BusABC) -> bool:
    """Whether the interface applies ``can_filters`` itself (kernel or hardware), not in python-can's recv."""
    return type(bus)._apply_filters is not can.BusABC._apply_filters


def open_bus(
    interface: str,
    channel: str,
    bitrate: int,
    listen_only: bool,
    slcan_open_delay_s: float,
    can_filters: list[CanFilter] | None = None,
) -> can.BusABC:
    """A python-can bus; slcan (read in bulk) opens with ``L`` when listen-only (other interfaces: docs/can.md).

    ``can_filters`` are applied only where the interface filters natively; elsewhere the driver's own lookup
    by id is as cheap as python-can's software filter and still counts the unknown ids.
    """
    bus: can.BusABC
    if interface == "slcan":
        bus = BulkSlcanBus(
            channel,
            bitrate=bitrate,
            sleep_after_open=slcan_open_delay_s,
            listen_only=listen_only,
            can_filters=can_filters,
        )
    else:
        bus = can.Bus(interface=interface, channel=channel, bitrate=bitrate)
        if can_filters and filters_natively(bus):
            bus.set_filters(can_filters)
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
    """The worker: frames in, VehicleSpeed out, Alerts out as frames when a transmit bus is configured.

    :meth:`handle` is the per-frame path (after the interface's receive): the route of the frame's id from a
    table filled once per id, the handler of a configured message, the counters; :meth:`flush_health` gives the
    counters to health.
    """

    def __init__(self, proc: Process, name: str) -> None:
        self.proc = proc
        self.name = name
        self.cfg: CanConfig = proc.cfg.can[name]
        self.source = proc.name
        self.counts: Counter[str] = Counter()
        self.seq = 0
        self.decoder: Decoder | None = None
        self._routes: dict[int, Handler | None] = {}
        self._filters: list[CanFilter] | None = None
        self._speeds = 0
        self._yaw_rps: float | None = None
        self._yaw_mono_s = 0.0
        self._last_status = 0.0
        self._last_flush = 0.0
        self._flushed: Counter[str] = Counter()  # what health has been given so far
        self._last_detail: dict[str, str] = {}  # the newest detail of each error kind since the last flush
        self._reader_counted: tuple[object, int, int] = (None, 0, 0)  # (bus, filtered, malformed) counted
        self._lag_s = 0.0
        self._lag_max_s = 0.0
        self._device = {"rx": "n/a", "tx": "n/a"}
        c = self.cfg
        mode = "listen-only" if c.listen_only else "normal"
        self.rx = Link(
            f"can {c.interface} {c.channel} ({mode})",
            lambda: open_bus(c.interface, c.channel, c.bitrate, c.listen_only, c.slcan_open_delay_s, self._filters),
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

    def set_decoder(self, decoder: Decoder) -> None:
        """Decode with ``decoder``; the interface filters pass its messages only (all frames when recording)."""
        self.decoder = decoder
        self._routes = {}
        self._filters = None if self.recorder is not None else decoder.can_filters()

    def _set_device(self, which: str, state: str) -> None:
        self._device[which] = state
        text = self._device["rx"] if self.tx is None else f"rx {self._device['rx']}; tx {self._device['tx']}"
        self.proc.health.set_device(text)

    # ---- the loop -----------------------------------------------------------------------------------------
    def run(self) -> None:
        proc = self.proc
        try:
            self.set_decoder(make_decoder(self.cfg))
        except DbcError as exc:
            self._fail_forever("dbc", str(exc))
            return
        bus = proc.require_bus()
        pub = bus.publisher(keys.vehicle_speed(proc.vehicle, self.name), VehicleSpeed, latest=False)
        alerts = bus.inbox() if self.tx is not None else None  # side only: the worker waits on the CAN bus
        if alerts is not None:
            alerts.side(keys.tracker_alert(proc.vehicle), Alert, self._send_alert, depth=1000)
        log.info(
            "can driver protocol=%s dbc=%s interface=%s channel=%s listen_only=%s transmit=%s filters=%s",
            self.cfg.protocol,
            self.cfg.dbc,
            self.cfg.interface,
            self.cfg.channel,
            self.cfg.listen_only,
            "none" if self.cfg.transmit is None else f"{self.cfg.transmit.channel} ({self.cfg.transmit.frame})",
            "none (recording every frame)"
            if self._filters is None
            else " ".join(f"{f['can_id']:X}/{f['can_mask']:X}" for f in self._filters),
        )
        try:
            while proc.running:
                proc.progress()
                n = self._receive(pub)
                if alerts is not None:
                    self._send_alerts(alerts)
                self._status()
                if 0 < n < COALESCE_BELOW:
                    proc.wait(RECV_COALESCE_S)
        finally:
            self.rx.close()
            if self.tx is not None:
                self.tx.close()
            if self.recorder is not None:
                self.recorder.close()
            self.flush_health()  # the final counters (the runtime publishes them once more after the worker)
            log.info("counts %s", " ".join(f"{k}={v}" for k, v in sorted(self.counts.items())))

    def _fail_forever(self, kind: str, message: str) -> None:
        """A config problem no retry can fix: report it in health until stopped."""
        log.error("%s: %s", kind, message)
        self.proc.health.error(kind, message)
        self.proc.health.set_state("error", message)
        while self.proc.running:
            self.proc.progress()
            self.proc.wait(0.5)

    def _receive(self, pub: Publication[VehicleSpeed]) -> int:
        """Up to BATCH_FRAMES frames: wait up to RECV_TIMEOUT_S for the first, then take what is there. How many."""
        rx = self.rx.get()
        if rx is None:
            self.proc.wait(min(RECV_TIMEOUT_S, max(0.0, self.rx.backoff.next_mono - time.monotonic())))
            return 0
        newest = 0.0
        n = 0
        try:
            msg = rx.recv(timeout=RECV_TIMEOUT_S)
            while msg is not None:
                if msg.is_error_frame:
                    if self._error_frame(msg):
                        break  # bus-off: the link is closed
                else:
                    self.handle(msg, time.monotonic_ns(), pub)
                    newest = msg.timestamp
                n += 1
                if n >= BATCH_FRAMES:
                    break
                msg = rx.recv(timeout=0)
        except (can.CanError, OSError, ValueError) as exc:
            self.proc.health.error("device", f"{self.cfg.channel}: {exc}")
            self.rx.lost(str(exc))
        if newest > 0:
            self._lag_s = max(0.0, time.time() - newest)
            self._lag_max_s = max(self._lag_max_s, self._lag_s)
        if isinstance(rx, BulkSlcanBus):
            self._count_reader(rx)
        if time.monotonic() - self._last_flush >= HEALTH_FLUSH_S:
            self.flush_health()
        return n

    def _error_frame(self, msg: can.Message) -> bool:
        """Count a SocketCAN error frame; True when it was bus-off (the link is then closed and retried)."""
        self.counts["error_frame"] += 1
        if msg.arbitration_id & CAN_ERR_CRTL and len(msg.data) > 1 and msg.data[1] & CAN_ERR_CRTL_RX_OVERFLOW:
            self.counts["overflow"] += 1  # the controller lost at least one frame
        if msg.arbitration_id & CAN_ERR_BUSOFF:
            self.proc.health.error("bus_off", f"{self.cfg.channel}: bus-off")
            self.rx.lost("bus-off")
            self._set_device("rx", "bus-off (retrying)")
            return True
        return False

    def _count_reader(self, rx: BulkSlcanBus) -> None:
        """Frames the slcan reader filtered (unknown ids) or could not parse, since last counted."""
        bus, filtered, malformed = self._reader_counted
        if bus is not rx:
            filtered = malformed = 0
        if rx.filtered != filtered:
            n = rx.filtered - filtered
            self.counts["frames"] += n
            self.counts["unknown"] += n
        if rx.malformed != malformed:
            self.counts["malformed"] += rx.malformed - malformed
            self._last_detail["malformed"] = rx.last_malformed
        self._reader_counted = (rx, rx.filtered, rx.malformed)

    def handle(self, msg: can.Message, recv_mono_ns: int, pub: Publication[VehicleSpeed]) -> None:
        """One received data frame: recorded, routed by id, decoded when configured, published when due."""
        counts = self.counts
        counts["frames"] += 1
        if self.recorder is not None:
            try:
                self.recorder.write(msg)
            except OSError as exc:
                self.proc.health.error("record", str(exc))
        can_id = msg.arbitration_id
        key = can_id | EXTENDED_KEY if msg.is_extended_id else can_id
        handler = self._routes.get(key, _UNSEEN)
        if handler is _UNSEEN:
            handler = self._route(can_id, msg.is_extended_id, key)
        if handler is None:
            counts["unknown"] += 1
            return
        out = handler(msg.data)
        kind = out.kind
        counts[kind] += 1
        if kind == "speed":
            self._speed(out, msg, recv_mono_ns, pub)
        elif kind == "yaw":
            self._yaw_rps, self._yaw_mono_s = out.yaw_rate_rps, recv_mono_ns / 1e9
        elif kind in ERROR_KINDS:
            self._error(out)

    def _route(self, can_id: int, extended: bool, key: int) -> Handler | None:
        if self.decoder is None:
            raise RuntimeError("CanDriver.handle before set_decoder")
        handler = self.decoder.route(can_id, extended)
        if len(self._routes) < MAX_ROUTES:
            self._routes[key] = handler
        return handler

    def _error(self, out: Outcome) -> None:
        self._last_detail[out.kind] = out.detail
        n = self.counts[out.kind]
        if n <= LOGGED_ERRORS_PER_KIND or n % 1000 == 0:
            log.warning("dropped frame (%s #%d): %s", out.kind, n, out.detail)

    def _speed(self, out: Outcome, msg: can.Message, recv_mono_ns: int, pub: Publication[VehicleSpeed]) -> None:
        self._speeds += 1
        if (self._speeds - 1) % self.cfg.decimation:
            return
        yaw = None
        if self._yaw_rps is not None and recv_mono_ns / 1e9 - self._yaw_mono_s <= self.cfg.yaw_max_age_s:
            yaw = self._yaw_rps
        stamp_ns = int(msg.timestamp * 1e9) if msg.timestamp > 0 else time.time_ns()
        assert out.speed_mps is not None
        pub.put(
            VehicleSpeed(
                stamp_ns=stamp_ns,
                recv_mono_ns=recv_mono_ns,
                seq=self.seq,
                source=self.source,
                clock="host",
                speed_mps=out.speed_mps,
                yaw_rate_rps=yaw,
                signal=out.signal,
            )
        )
        self.seq += 1
        self.counts["published"] += 1

    def flush_health(self) -> None:
        """The counters since the last flush to health: input and output rates, errors, RealTime."""
        self._last_flush = time.monotonic()
        health, c, done = self.proc.health, self.counts, self._flushed
        for kind in INPUT_KINDS:
            if c[kind] > done[kind]:
                health.input(kind, c[kind] - done[kind])
        if c["published"] > done["published"]:
            health.output("speed", c["published"] - done["published"])
        for kind, detail in self._last_detail.items():
            if c[kind] > done[kind]:
                health.error(kind, detail, n=c[kind] - done[kind])
        self._last_detail.clear()
        self._flushed = c.copy()
        health.set_realtime(
            RealTime(
                unit="can_frames",
                received=c["frames"],
                processed=c["frames"],
                dropped=c["overflow"],
                published=c["published"],
                lag_s=round(self._lag_s, 4),
                lag_max_s=round(self._lag_max_s, 4),
            )  # shedding stays "": the CAN driver never sheds
        )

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
        self.flush_health()  # at least once a second, frames or not
        c = self.counts
        counts = " ".join(f"{k}={c[k]}" for k in ("frames", "published", "unknown", "checksum", "range", "length"))
        if self.rx.bus is not None:
            self.proc.health.set_state("ok", counts)
        else:  # the reason first: `pothole health` shows it beside the state
            self.proc.health.set_state("degraded", f"can {self.cfg.channel} {self._device['rx']}; {counts}")


def run(cfg: Config, name: str, args: argparse.Namespace) -> int:
    def worker(proc: Process) -> None:
        CanDriver(proc, name).run()

    return run_process(process_name("can", name), cfg, worker, log_level=getattr(args, "log_level", "INFO"))
