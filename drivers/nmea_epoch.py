"""Merging the sentences of one NMEA epoch (RMC, GGA, VTG, GST, GSA, GLL, GNS, ZDA) into one fix.

The rules follow gpsd's NMEA driver so that our fixes agree with gpsd's on the same bytes:

* An epoch (gpsd's "reporting cycle") starts when a timed sentence carries a time of day different from the
  previous timed sentence's; the fix is then cleared. Timed: RMC with status A/D, GGA, GLL, GNS, ZDA.
* The sentence type that was the last timed one before a new epoch started is learnt as the cycle ender;
  when it arrives again the epoch is reported at once (no waiting for the next epoch).
* Mode (gpsd TPV mode: 1 no fix, 2 2D, 3 3D) is set by each sentence in turn, as gpsd sets it: RMC A gives
  2D (3D when >3 satellites are in use or the epoch already has an altitude, or the last epoch was 3D), RMC V
  no fix; GGA 2D, 3D with altitude and >= 4 satellites, no fix with < 3 satellites or a repeated timestamp;
  GSA its fix type (except a GPGSA after GLGSA/BDGSA/GNGSA was seen); a 3D fix is not downgraded to 2D
  within an epoch once an altitude is known.
* Quality (gpsd's status): GGA quality 0..8 and the FAA mode letter of RMC/GNS mapped as gpsd maps them.
* UTC: the date from RMC (ddmmyy, century 2000) or ZDA, the time of day from the sentence; a time of day
  before the previous one's hour rolls the date over midnight. Without a known date there is no UTC.
* RMC validity is read from the fields (status A/D, FAA mode not N), not from pynmea2's ``is_valid``, which
  reads the NMEA 4.1 nav-status field "V" (u-blox: "not provided") as invalid.
"""

from __future__ import annotations

import calendar
import math
import time
from dataclasses import dataclass
from typing import Literal

import pynmea2

KNOTS_TO_MPS = 1852.0 / 3600.0
Quality = Literal["none", "gps", "dgps", "pps", "rtk_fixed", "rtk_float", "dead_reckoning", "manual", "simulated"]

_GGA_QUALITY: dict[int, Quality] = {
    0: "none",
    1: "gps",
    2: "dgps",
    3: "pps",
    4: "rtk_fixed",
    5: "rtk_float",
    6: "dead_reckoning",
    7: "manual",
    8: "simulated",
}
# gpsd's faa_mode(): A autonomous, D differential, E estimated, F float RTK, R fixed RTK, P precise,
# M manual and S simulator (gpsd reports both as simulated), N/C/U not valid.
_FAA_QUALITY: dict[str, Quality] = {
    "A": "gps",
    "D": "dgps",
    "E": "dead_reckoning",
    "F": "rtk_float",
    "R": "rtk_fixed",
    "P": "dgps",
    "M": "simulated",
    "S": "simulated",
    "N": "none",
    "C": "none",
    "U": "none",
    "": "none",
}
# gpsd TPV "status" numbers, for comparing with gpsd's output
GPSD_STATUS: dict[Quality, int] = {
    "none": 0,
    "gps": 1,
    "dgps": 2,
    "rtk_fixed": 3,
    "rtk_float": 4,
    "dead_reckoning": 5,
    "manual": 7,
    "simulated": 8,
    "pps": 9,
}
_TIMED = frozenset({"RMC", "GGA", "GLL", "GNS", "ZDA"})
_MODE_NONE, _MODE_NO_FIX, _MODE_2D, _MODE_3D = 0, 1, 2, 3


@dataclass(frozen=True)
class Epoch:
    """The merged state of one epoch. tod_s: UTC seconds of day of the epoch (None before any time)."""

    tod_s: float | None
    utc_ns: int | None
    mode: int
    quality: Quality
    lat_deg: float | None = None
    lon_deg: float | None = None
    alt_m: float | None = None
    speed_mps: float | None = None
    course_deg: float | None = None
    hdop: float | None = None
    satellites: int | None = None
    h_acc_m: float | None = None
    rmc_valid: bool | None = None  # RMC status A/D with FAA mode not N; None when the epoch had no RMC
    sentences: int = 0
    last_recv_mono_ns: int = 0  # host monotonic ns at receipt of the epoch's last sentence
    time_recv_wall_ns: int = 0  # host wall ns at receipt of the first sentence that gave the epoch's UTC

    @property
    def valid(self) -> bool:
        """A position fix the receiver stands behind: mode 2D/3D, a quality other than none, RMC not void."""
        return self.mode >= _MODE_2D and self.quality != "none" and self.rmc_valid is not False


def _float(s: str) -> float | None:
    if not s:
        return None
    try:
        v = float(s)
    except ValueError:
        return None
    return v if math.isfinite(v) else None


def _atoi(s: str) -> int:
    """C atoi: leading digits, 0 when none."""
    digits = ""
    for i, ch in enumerate(s.strip()):
        if ch.isdigit() or (i == 0 and ch in "+-"):
            digits += ch
        else:
            break
    try:
        return int(digits)
    except ValueError:
        return 0


def _latlon(lat: str, ns: str, lon: str, ew: str) -> tuple[float, float] | None:
    """DDMM.mmmm / DDDMM.mmmm with hemisphere letters, as degrees; None when a field is empty or bad."""
    if not (lat and ns and lon and ew):
        return None

    def deg(field: str) -> float:
        if "." not in field:
            raise ValueError(field)
        whole, frac = field.split(".", 1)
        minutes = int(whole)
        degrees = minutes // 100
        return (degrees * 60 + (minutes - degrees * 100) + float("0." + (frac or "0"))) / 60.0

    try:
        la, lo = deg(lat), deg(lon)
    except ValueError:
        return None
    if ns == "S":
        la = -la
    if ew == "W":
        lo = -lo
    return la, lo


def _tod_ns(hhmmss: str) -> int | None:
    """hhmmss[.sss] as nanoseconds of the day (exact: no float rounding)."""
    if len(hhmmss) < 6 or not hhmmss[:6].isdigit():
        return None
    h, m, s = int(hhmmss[0:2]), int(hhmmss[2:4]), int(hhmmss[4:6])
    frac_ns = 0
    digits = hhmmss[7:16]
    if len(hhmmss) > 7 and hhmmss[6] == "." and digits.isdigit():
        frac_ns = int(digits) * 10 ** (9 - len(digits))
    return ((h * 60 + m) * 60 + s) * 1_000_000_000 + frac_ns


@dataclass
class _Fix:
    mode: int = _MODE_NONE
    quality: Quality = "none"
    quality_set: bool = False
    utc_ns: int | None = None
    lat: float | None = None
    lon: float | None = None
    alt: float | None = None
    speed: float | None = None
    course: float | None = None
    hdop: float | None = None
    satellites: int | None = None
    h_acc: float | None = None
    rmc_valid: bool | None = None
    sentences: int = 0
    recv_mono_ns: int = 0
    time_recv_wall_ns: int = 0


def _values(fx: _Fix) -> tuple[object, ...]:
    return (
        fx.mode,
        fx.quality,
        fx.utc_ns,
        fx.lat,
        fx.lon,
        fx.alt,
        fx.speed,
        fx.course,
        fx.hdop,
        fx.satellites,
        fx.h_acc,
        fx.rmc_valid,
    )


class EpochMerger:
    """Feed parsed sentences in stream order; get the epochs they complete.

    :meth:`push` returns the epochs that a sentence completed (usually none or one): the previous epoch
    when a new one starts, or the current one when its learnt cycle-ending sentence arrives. An epoch that
    changes after it was reported (late sentences of the same time) is reported again when it closes.
    :meth:`current` is the merged state now (what gpsd's latest TPV shows); :meth:`flush` closes the
    epoch (end of stream, or the line went quiet).
    """

    def __init__(self, century: int = 2000) -> None:
        self.century = century
        self._date: tuple[int, int, int] | None = None  # y, m, d
        self._hour = -1
        self._tod_ns: int | None = None
        self._this_tod: float | None = None
        self._last_tod: float | None = None
        self._enders: set[str] = set()
        self._lasttag = ""
        self._fix = _Fix()
        self._lastfix = _Fix()
        self._lastfix_had_alt = False
        self._sats_used = 0
        self._last_gga_talker = ""
        self._last_gga_time = ""
        self._latch_mode = False
        self._last_gsa_talker = ""
        self._seen_other_gsa = False
        self._dirty = False
        self._pend: dict[str, object] = {}
        self.sentences = 0
        self.epochs = 0

    # -- public -----------------------------------------------------------------------------------
    def push(self, msg: pynmea2.NMEASentence, recv_mono_ns: int = 0, recv_wall_ns: int = 0) -> list[Epoch]:
        out: list[Epoch] = []
        if not isinstance(msg, pynmea2.TalkerSentence):
            return out  # proprietary sentences carry nothing we merge
        stype = msg.sentence_type
        talker = msg.talker
        f = [stype, *msg.data]  # gpsd's field[] numbering: field[1] is the first data field
        self.sentences += 1
        latch_time: float | None = None
        changed = True
        mode_before = self._fix.mode
        if stype != "GSA":
            self._last_gsa_talker = ""
        if stype == "RMC":
            latch_time = self._rmc(f)
        elif stype == "GGA":
            latch_time = self._gga(f, talker)
        elif stype == "GLL":
            latch_time = self._gll(f)
        elif stype == "GNS":
            latch_time = self._gns(f)
        elif stype == "ZDA":
            latch_time = self._zda(f)
        elif stype == "VTG":
            self._vtg(f)
        elif stype == "GSA":
            self._gsa(f, talker)
        elif stype == "GST":
            self._gst(f)
        else:
            changed = False
        report = False
        if latch_time is not None:
            self._last_tod, self._this_tod = self._this_tod, latch_time
            if self._last_tod is not None and abs(self._this_tod - self._last_tod) > 0.01:
                # a new epoch: report the previous one if it changed since, learn its ender, clear
                if self._lasttag:
                    self._enders.add(self._lasttag)
                done = self._close_before_new()
                if done is not None:
                    out.append(done)
            self._lasttag = stype
            report = stype in self._enders
        if changed:
            self._apply_pending(recv_mono_ns, mode_before, recv_wall_ns)
        if report and self._dirty:
            out.append(self._report())
        return out

    def current(self) -> Epoch:
        return self._epoch(self._fix)

    def flush(self) -> Epoch | None:
        """Report the open epoch if it changed since it was last reported."""
        return self._report() if self._dirty else None

    # -- epoch bookkeeping -------------------------------------------------------------------------
    def _close_before_new(self) -> Epoch | None:
        done = self._report() if self._dirty else None
        self._lastfix = self._fix
        self._lastfix_had_alt = self._fix.alt is not None or self._lastfix_had_alt
        self._fix = _Fix(sentences=0)
        # the sentence that opened the new epoch was already decoded into _pending
        return done

    def _report(self) -> Epoch:
        self._dirty = False
        self.epochs += 1
        return self._epoch(self._fix)

    def _epoch(self, fx: _Fix) -> Epoch:
        return Epoch(
            tod_s=self._this_tod,
            utc_ns=fx.utc_ns,
            mode=fx.mode,
            quality=fx.quality,
            lat_deg=fx.lat,
            lon_deg=fx.lon,
            alt_m=fx.alt,
            speed_mps=fx.speed,
            course_deg=fx.course,
            hdop=fx.hdop,
            satellites=fx.satellites,
            h_acc_m=fx.h_acc,
            rmc_valid=fx.rmc_valid,
            sentences=fx.sentences,
            last_recv_mono_ns=fx.recv_mono_ns,
            time_recv_wall_ns=fx.time_recv_wall_ns,
        )

    # Each sentence handler records what it sets in self._pend (applied after any epoch change, so that
    # the sentence that starts an epoch lands in the new one).
    def _begin(self) -> dict[str, object]:
        self._pend = {}
        return self._pend

    def _apply_pending(self, recv_mono_ns: int, mode_before: int, recv_wall_ns: int) -> None:
        pend = self._pend
        fx = self._fix
        before = _values(fx)
        if "mode" in pend:
            new_mode = int(pend["mode"])  # type: ignore[call-overload,unused-ignore]
            # gpsd: do not downgrade a 3D fix to 2D within an epoch once an altitude is known
            if (
                mode_before == _MODE_3D
                and new_mode != _MODE_NO_FIX
                and (self._lastfix_had_alt or self._lastfix.alt is not None)
            ):
                new_mode = _MODE_3D
            fx.mode = new_mode
        for name in ("utc_ns", "lat", "lon", "alt", "speed", "course", "hdop", "satellites", "h_acc", "rmc_valid"):
            if name in pend:
                setattr(fx, name, pend[name])
        if pend.get("utc_ns") is not None and fx.time_recv_wall_ns == 0:
            fx.time_recv_wall_ns = recv_wall_ns
        if "quality" in pend:
            fx.quality = pend["quality"]  # type: ignore[assignment,unused-ignore]
            fx.quality_set = True
        fx.sentences += 1
        fx.recv_mono_ns = recv_mono_ns
        if fx.sentences == 1 or _values(fx) != before:  # an epoch reported again only when it changed
            self._dirty = True
        self._pend = {}

    def _utc(self, tod: float) -> int | None:
        if self._date is None or self._tod_ns is None:
            return None
        y, m, d = self._date
        return calendar.timegm((y, m, d, 0, 0, 0)) * 1_000_000_000 + self._tod_ns

    def _merge_time(self, hhmmss: str) -> float | None:
        """Seconds of day of the sentence's time (kept exactly in ns for the UTC), or None when malformed."""
        tod_ns = _tod_ns(hhmmss)
        if tod_ns is None:
            return None
        self._tod_ns = tod_ns
        tod = tod_ns / 1e9
        hour = int(tod // 3600)
        if self._date is not None and hour < self._hour:  # midnight wrap
            y, m, d = self._date
            t = calendar.timegm((y, m, d, 0, 0, 0)) + 86400
            tm = time.gmtime(t)
            self._date = (tm.tm_year, tm.tm_mon, tm.tm_mday)
        self._hour = hour
        return tod

    def _merge_ddmmyy(self, s: str) -> bool:
        if len(s) != 6 or not s.isdigit():
            return False
        d, m, yy = int(s[0:2]), int(s[2:4]), int(s[4:6])
        year = self.century + yy
        if year >= 2080:
            year -= 100
        if not (1 <= m <= 12 and 1 <= d <= 31):
            return False
        self._date = (year, m, d)
        return True

    # -- sentences ---------------------------------------------------------------------------------
    def _rmc(self, f: list[str]) -> float | None:
        p = self._begin()
        f = f + [""] * (14 - len(f))
        status = f[2][:1]
        faa = f[12][:1]
        latch: float | None = None
        if status not in ("A", "D"):
            p["mode"] = _MODE_NO_FIX
            p["quality"] = "none"
            p["rmc_valid"] = False
            if not f[1] or not f[9]:
                self._date = None
            return None
        if f[1] and f[9] and self._merge_ddmmyy(f[9]):
            tod = self._merge_time(f[1])
            if tod is not None:
                p["utc_ns"] = self._utc(tod)
                latch = tod
        ll = _latlon(f[3], f[4], f[5], f[6])
        quality: Quality
        if ll is not None:
            quality = "dgps" if status == "D" else "gps"
            p["lat"], p["lon"] = ll
            if self._lastfix.mode <= _MODE_2D:
                p["mode"] = _MODE_2D
            else:
                p["mode"] = _MODE_3D
        else:
            quality = "none"
            p["mode"] = _MODE_NO_FIX
        if (v := _float(f[7])) is not None:
            p["speed"] = v * KNOTS_TO_MPS
        if (v := _float(f[8])) is not None:
            p["course"] = v
        if faa:  # gpsd reads a missing FAA field as "no status"; we keep the status letter's quality
            quality = _FAA_QUALITY.get(faa, "gps")
        if self._sats_used > 3 or self._fix.alt is not None:
            p["mode"] = _MODE_3D
        p["quality"] = quality
        p["rmc_valid"] = faa != "N"
        return latch

    def _gga(self, f: list[str], talker: str) -> float | None:
        p = self._begin()
        f = f + [""] * (15 - len(f))
        last_talker = self._last_gga_talker
        self._last_gga_talker = talker
        if f[6]:
            q = _atoi(f[6])
            if q in _GGA_QUALITY:
                p["quality"] = _GGA_QUALITY[q]
        if last_talker and last_talker != talker:
            self._latch_mode = False
        else:
            self._latch_mode = f[1] == self._last_gga_time
        if self._latch_mode:
            p["quality"] = "none"
        else:
            self._last_gga_time = f[1]
        sats = _atoi(f[7])
        latch = self._time_of_day(p, f[1])
        ll = _latlon(f[2], f[3], f[4], f[5])
        if ll is not None:
            mode = _MODE_2D
            p["lat"], p["lon"] = ll
            if f[9]:
                alt = _float(f[9])
                if alt is not None:
                    p["alt"] = alt
                if sats >= 4:
                    mode = _MODE_3D
            if sats < 3:
                mode = _MODE_NO_FIX
        else:
            mode = _MODE_NO_FIX
        p["mode"] = _MODE_NO_FIX if self._latch_mode else mode
        if f[7]:
            p["satellites"] = sats
        if (h := _float(f[8])) is not None and h < 99.0:
            p["hdop"] = h
        return latch

    def _time_of_day(self, p: dict[str, object], field: str) -> float | None:
        """The sentence's time of day (merged into the epoch), and its UTC once the date is known; None if absent."""
        tod = self._merge_time(field) if field else None
        if tod is not None and self._date is not None:
            p["utc_ns"] = self._utc(tod)
        return tod

    def _gll(self, f: list[str]) -> float | None:
        p = self._begin()
        f = f + [""] * (8 - len(f))
        latch = self._time_of_day(p, f[5])
        ll = _latlon(f[1], f[2], f[3], f[4]) if f[6] == "A" and f[7] != "N" else None
        if ll is not None:
            p["lat"], p["lon"] = ll
            p["quality"] = _FAA_QUALITY.get(f[7][:1], "gps") if f[7] else "gps"
            if self._fix.alt is not None or self._sats_used > 3:
                p["mode"] = _MODE_3D
            elif self._fix.mode < _MODE_2D or (self._lastfix.alt is None):
                p["mode"] = _MODE_2D
        else:
            p["quality"] = "none"
            p["mode"] = _MODE_NO_FIX
        return latch

    def _gns(self, f: list[str]) -> float | None:
        p = self._begin()
        f = f + [""] * (14 - len(f))
        latch = self._time_of_day(p, f[1])
        faa = f[6][:1]
        if faa in ("", "N"):
            p["mode"] = _MODE_NO_FIX
            return latch
        if f[13][:1] in ("U", "V"):
            return latch
        sats = _atoi(f[7])
        ll = _latlon(f[2], f[3], f[4], f[5])
        if ll is not None:
            p["lat"], p["lon"] = ll
            p["mode"] = _MODE_2D
            alt = _float(f[9])
            if alt is not None:
                p["alt"] = alt
                if sats > 3:
                    p["mode"] = _MODE_3D
        else:
            p["mode"] = _MODE_NO_FIX
        if (h := _float(f[8])) is not None:
            p["hdop"] = h
        p["quality"] = _FAA_QUALITY.get(faa, "gps")
        return latch

    def _zda(self, f: list[str]) -> float | None:
        p = self._begin()
        f = f + [""] * (5 - len(f))
        if not (f[1] and f[2] and f[3] and f[4]):
            return None
        try:
            d, m, y = int(f[2]), int(f[3]), int(f[4])
        except ValueError:
            return None
        if not (1 <= m <= 12 and 1 <= d <= 31 and y > 1980):
            return None
        tod = self._merge_time(f[1])
        if tod is None:
            return None
        self._date = (y, m, d)
        self.century = y - y % 100
        p["utc_ns"] = self._utc(tod)
        return tod

    def _vtg(self, f: list[str]) -> None:
        p = self._begin()
        f = f + [""] * (10 - len(f))
        if not f[1] or not f[5]:
            return
        if len(f) > 9 and f[9][:1] in ("E", "N"):
            return
        if (c := _float(f[1])) is not None:
            p["course"] = c
        if (v := _float(f[5])) is not None:
            p["speed"] = v * KNOTS_TO_MPS

    def _gsa(self, f: list[str], talker: str) -> None:
        p = self._begin()
        count = len(f)
        last_last = self._last_gsa_talker
        t = talker[1:2]
        if count < 18 or self._latch_mode:
            self._last_gsa_talker = t
            return
        mode_set = f[2][:1] != "E"
        mode = _atoi(f[2])
        if count <= 19 and (h := _float(f[16])) is not None and h < 99.0:
            p["hdop"] = h
        if last_last == "" or (t == last_last and t != "N"):
            self._sats_used = 0
        self._last_gsa_talker = t
        if t != "P":
            self._seen_other_gsa = True
        self._sats_used += sum(1 for x in f[3 : count - 3] if _atoi(x) > 0)
        if self._seen_other_gsa and t == "P":
            return  # gpsd ignores a GPGSA's mode once it has seen GNGSA/GLGSA/BDGSA
        if mode_set or (t == "N" and last_last != "N"):
            p["mode"] = mode

    def _gst(self, f: list[str]) -> None:
        p = self._begin()
        f = f + [""] * (9 - len(f))
        lat_sd, lon_sd = _float(f[6]), _float(f[7])
        if lat_sd is not None and lon_sd is not None:
            p["h_acc"] = math.hypot(lat_sd, lon_sd)
