"""gpsd as the source instead of a serial port: gpsd://host:port (gpsd's JSON protocol, ?WATCH).

gpsd sends several TPV reports per epoch as sentences arrive; the last TPV of each time is the epoch
(reported when a TPV of another time arrives, or the socket has been quiet for ``idle_s``). SKY gives
satellites used and HDOP, GST the horizontal accuracy. Bad JSON is counted, never fatal; a lost
connection is retried with backoff.
"""

from __future__ import annotations

import calendar
import contextlib
import datetime as dt
import json
import logging
import socket
import time
from typing import Any
from urllib.parse import urlsplit

from drivers.nmea_epoch import Epoch, Quality

log = logging.getLogger("drivers.gps.gpsd")

WATCH = b'?WATCH={"enable":true,"json":true};\n'
_STATUS: dict[int, Quality] = {
    1: "gps",
    2: "dgps",
    3: "rtk_fixed",
    4: "rtk_float",
    5: "dead_reckoning",
    6: "dead_reckoning",
    7: "manual",
    8: "simulated",
    9: "pps",
}


def parse_gpsd_url(url: str) -> tuple[str, int]:
    parts = urlsplit(url)
    if parts.scheme != "gpsd" or not parts.hostname:
        raise ValueError(f"not a gpsd URL (gpsd://host:port): {url!r}")
    return parts.hostname, parts.port or 2947


def iso_to_ns(text: str) -> int:
    t = dt.datetime.fromisoformat(text.replace("Z", "+00:00"))
    return calendar.timegm(t.utctimetuple()) * 1_000_000_000 + t.microsecond * 1000


def _num(rec: dict[str, Any], key: str) -> float | None:
    v = rec.get(key)
    return float(v) if isinstance(v, int | float) else None


class GpsdSource:
    def __init__(self, url: str, reconnect_max_s: float = 5.0, idle_s: float = 0.2) -> None:
        self.host, self.port = parse_gpsd_url(url)
        self.reconnect_max_s = reconnect_max_s
        self.idle_s = idle_s
        self.state = "closed"
        self.failures = 0
        self.bad_records = 0
        self.last_error = ""
        self._sock: socket.socket | None = None
        self._buf = b""
        self._pending: dict[str, Any] | None = None
        self._pending_mono = 0
        self._last_data = 0.0
        self._sky: dict[str, Any] = {}
        self._gst: dict[str, Any] = {}
        self._backoff = 0.1
        self._next_try = 0.0

    def _connect(self) -> bool:
        if time.monotonic() < self._next_try:
            time.sleep(0.05)
            return False
        try:
            s = socket.create_connection((self.host, self.port), timeout=1.0)
            s.settimeout(0.05)
            s.sendall(WATCH)
        except OSError as exc:
            self._fail(f"connect {self.host}:{self.port}: {exc}")
            return False
        self._sock = s
        self.state = "open"
        self._backoff = 0.1
        log.info("gpsd connected host=%s port=%d", self.host, self.port)
        return True

    def _fail(self, message: str) -> None:
        self.failures += 1
        self.last_error = message
        log.warning("gpsd %s", message)
        self.close("down")
        self._next_try = time.monotonic() + self._backoff
        self._backoff = min(self._backoff * 2, self.reconnect_max_s)

    def poll(self) -> list[Epoch]:
        """Epochs completed by what arrived within ~50 ms."""
        out: list[Epoch] = []
        if self._sock is None and not self._connect():
            return out
        assert self._sock is not None
        try:
            chunk = self._sock.recv(65536)
            if not chunk:
                self._fail("gpsd closed the connection")
                return self._flush_into(out)
        except TimeoutError:
            chunk = b""
        except OSError as exc:
            self._fail(f"read: {exc}")
            return self._flush_into(out)
        if chunk:
            self._last_data = time.monotonic()
            self._buf += chunk
            *lines, self._buf = self._buf.split(b"\n")
            for line in lines:
                self._record(line, out)
        elif self._pending is not None and time.monotonic() - self._last_data > self.idle_s:
            self._flush_into(out)
        return out

    def _flush_into(self, out: list[Epoch]) -> list[Epoch]:
        if self._pending is not None:
            out.append(self._epoch(self._pending, self._pending_mono))
            self._pending = None
        return out

    def _record(self, line: bytes, out: list[Epoch]) -> None:
        if not line.strip():
            return
        try:
            rec = json.loads(line)
            if not isinstance(rec, dict):
                raise ValueError("not a JSON object")
        except ValueError as exc:
            self.bad_records += 1
            self.last_error = f"bad gpsd JSON {line[:60]!r}: {exc}"
            return
        cls = rec.get("class")
        if cls == "SKY":
            self._sky = rec
        elif cls == "GST":
            self._gst = rec
        elif cls == "TPV":
            if self._pending is not None and self._pending.get("time") != rec.get("time"):
                self._flush_into(out)
            self._pending = rec
            self._pending_mono = time.monotonic_ns()

    def _epoch(self, tpv: dict[str, Any], recv_mono_ns: int) -> Epoch:
        mode = int(tpv.get("mode", 0) or 0)
        utc: int | None = None
        if isinstance(tpv.get("time"), str):
            try:
                utc = iso_to_ns(tpv["time"])
            except ValueError:
                self.bad_records += 1
                self.last_error = f"bad TPV time {tpv['time']!r}"
        quality: Quality = "none" if mode < 2 else _STATUS.get(int(tpv.get("status", 1) or 1), "gps")
        lat_err, lon_err = _num(self._gst, "lat"), _num(self._gst, "lon")
        sats = self._sky.get("uSat")
        return Epoch(
            tod_s=None,
            utc_ns=utc,
            mode=mode,
            quality=quality,
            lat_deg=_num(tpv, "lat"),
            lon_deg=_num(tpv, "lon"),
            alt_m=_num(tpv, "altMSL") if "altMSL" in tpv else _num(tpv, "alt"),
            speed_mps=_num(tpv, "speed"),
            course_deg=_num(tpv, "track"),
            hdop=_num(self._sky, "hdop"),
            satellites=int(sats) if isinstance(sats, int) else None,
            h_acc_m=(lat_err**2 + lon_err**2) ** 0.5 if lat_err is not None and lon_err is not None else None,
            last_recv_mono_ns=recv_mono_ns,
            time_recv_wall_ns=time.time_ns() if utc is not None else 0,
        )

    def close(self, state: str = "closed") -> None:
        if self._sock is not None:
            with contextlib.suppress(OSError):
                self._sock.close()
        self._sock = None
        self.state = state
