"""The NMEA framer + epoch merger against gpsd's own expected output (.chk) for each gpsd regression log.

For each epoch that gpsd reports, the last TPV of that epoch is compared with our merged state after the
same sentences: time, lat/lon (1e-7 degree), altitude, speed, mode. Epochs are keyed by the time field of
the latest timed sentence (RMC/GGA/GLL/GNS/ZDA) and how many times that time has changed, so logs whose
time runs backwards (bt451) or jumps (nmea-rtk) still line up. Known differences (from the data README):
rst39's .chk dates are 1024 GPS weeks late (compared modulo 1024 weeks); gpsd derives a speed from position
differences where the epoch has no RMC/VTG speed, or the receiver's speed was not used (not compared:
counted as "gpsd-derived speed"). Run this file as a script to print the per-log agreement table.
"""

from __future__ import annotations

import calendar
import contextlib
import datetime as dt
import json
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pynmea2
import pytest
from datapath import data_root, test_data

from drivers.nmea_epoch import Epoch, EpochMerger
from drivers.nmea_framer import NmeaFramer, NmeaLineError, check_line

LOGS = [
    "beidou-bd",
    "bt451",
    "bu353-glonass",
    "firefly-II",
    "garmin-10x",
    "hp58534a",
    "nl2008u",
    "nmea-rtk",
    "rst39",
    "telit-he910",
    "tn200",
    "triton400",
    "ublox-neo-m9n-nmea",
]
WEEKS_1024_NS = 1024 * 7 * 86400 * 10**9
_TIME_FIELD = {"RMC": 0, "GGA": 0, "GLL": 4, "GNS": 0, "ZDA": 0}  # index in pynmea2's data list


class EpochKeyer:
    """(number of time changes so far, time field) of the latest timed sentence: the same on both sides."""

    def __init__(self) -> None:
        self.last = ""
        self.run = 0

    def key(self, msg: pynmea2.NMEASentence) -> tuple[int, str] | None:
        if isinstance(msg, pynmea2.TalkerSentence) and msg.sentence_type in _TIME_FIELD:
            idx = _TIME_FIELD[msg.sentence_type]
            t = msg.data[idx] if len(msg.data) > idx else ""
            if t and t != self.last:
                self.last = t
                self.run += 1
        return (self.run, self.last) if self.last else None


@dataclass
class Ours:
    accepted: list[str] = field(default_factory=list)
    rejected: dict[str, int] = field(default_factory=dict)
    by_key: dict[tuple[int, str], Epoch] = field(default_factory=dict)


def run_ours(data: bytes, chunk: int = 0) -> Ours:
    """Frame, check, parse and merge ``data``; keep the merged state after the last sentence of each key."""
    framer = NmeaFramer()
    merger = EpochMerger()
    keyer = EpochKeyer()
    ours = Ours()
    chunks = [data] if chunk <= 0 else [data[i : i + chunk] for i in range(0, len(data), chunk)]
    for part in chunks:
        for line in framer.feed(part):
            try:
                text = check_line(line)
                msg = pynmea2.parse(text)
            except NmeaLineError as exc:
                ours.rejected[exc.kind] = ours.rejected.get(exc.kind, 0) + 1
                continue
            except pynmea2.ParseError:
                ours.rejected["parse"] = ours.rejected.get("parse", 0) + 1
                continue
            ours.accepted.append(text)
            merger.push(msg)
            k = keyer.key(msg)
            if k is not None:
                ours.by_key[k] = merger.current()
    return ours


@dataclass
class Gpsd:
    accepted: list[str] = field(default_factory=list)
    last_tpv: dict[tuple[int, str], dict[str, Any]] = field(default_factory=dict)


def read_chk(path: Path) -> Gpsd:
    keyer = EpochKeyer()
    g = Gpsd()
    k: tuple[int, str] | None = None
    for raw in path.read_text(errors="replace").splitlines():
        line = raw.strip()
        if line.startswith(("$", "!")):
            g.accepted.append(line)
            with contextlib.suppress(pynmea2.ParseError):
                k = keyer.key(pynmea2.parse(line, check=False))
        elif line.startswith("{"):
            rec = json.loads(line)
            if rec.get("class") == "TPV" and k is not None:
                g.last_tpv[k] = rec
    return g


def _iso_ns(s: str) -> int:
    t = dt.datetime.fromisoformat(s.replace("Z", "+00:00"))
    return calendar.timegm(t.utctimetuple()) * 10**9 + t.microsecond * 1000


@dataclass
class Agreement:
    log: str
    epochs: int = 0
    agreeing: int = 0
    derived_speed: int = 0  # epochs where gpsd's speed is its own estimate (no receiver speed to compare)
    mismatches: list[str] = field(default_factory=list)
    sentences_gpsd: int = 0
    sentences_ours: int = 0
    accept_diff: int = 0

    @property
    def percent(self) -> float:
        return 100.0 * self.agreeing / self.epochs if self.epochs else 100.0


def _close(a: float | None, b: float | None, tol: float) -> bool:
    return a is not None and b is not None and abs(a - b) <= tol


def compare(name: str, root: Path | None = None) -> Agreement:
    folder = (root or data_root()) / "nmea"
    ours = run_ours((folder / f"{name}.log").read_bytes())
    gpsd = read_chk(folder / f"{name}.log.chk")
    ag = Agreement(name, sentences_gpsd=len(gpsd.accepted), sentences_ours=len(ours.accepted))
    ag.accept_diff = len(set(gpsd.accepted) ^ set(ours.accepted))
    for key, tpv in gpsd.last_tpv.items():
        ag.epochs += 1
        mine = ours.by_key.get(key)
        why: list[str] = []
        if mine is None:
            why.append("no epoch")
        else:
            if tpv.get("mode") != mine.mode:
                why.append(f"mode {tpv.get('mode')} != {mine.mode}")
            if "time" in tpv:
                want = _iso_ns(tpv["time"])
                got = mine.utc_ns
                if got is None:
                    why.append("no time")
                elif got != want and not (name == "rst39" and (want - got) % WEEKS_1024_NS == 0):
                    why.append(f"time {tpv['time']} != {got}")
            if "lat" in tpv and not (_close(tpv["lat"], mine.lat_deg, 1e-7) and _close(tpv["lon"], mine.lon_deg, 1e-7)):
                why.append(f"latlon {tpv['lat']},{tpv['lon']} != {mine.lat_deg},{mine.lon_deg}")
            if "alt" in tpv and not _close(tpv["alt"], mine.alt_m, 1e-3):
                why.append(f"alt {tpv['alt']} != {mine.alt_m}")
            if "speed" in tpv:
                if mine.speed_mps is None:
                    ag.derived_speed += 1
                elif not _close(tpv["speed"], mine.speed_mps, 1.5e-3):
                    why.append(f"speed {tpv['speed']} != {mine.speed_mps}")
        if why:
            ag.mismatches.append(f"{key}: {'; '.join(why)}")
        else:
            ag.agreeing += 1
    return ag


def agreement_table(root: Path | None = None) -> str:
    rows = [
        "| log | epochs | agreeing | % | gpsd-derived speed | sentences gpsd/ours | notes |",
        "|---|---|---|---|---|---|---|",
    ]
    for name in LOGS:
        ag = compare(name, root)
        note = "; ".join(ag.mismatches[:2])
        rows.append(
            f"| {name} | {ag.epochs} | {ag.agreeing} | {ag.percent:.1f} | {ag.derived_speed} | "
            f"{ag.sentences_gpsd}/{ag.sentences_ours} | {note} |"
        )
    return "\n".join(rows)


@pytest.mark.parametrize("name", LOGS)
def test_merger_agrees_with_gpsd(name: str) -> None:
    test_data("nmea", f"{name}.log")
    ag = compare(name)
    assert ag.accept_diff == 0, f"{name}: accepted sentences differ from gpsd's ({ag.accept_diff})"
    assert ag.percent >= 99.0, f"{name}: {ag.agreeing}/{ag.epochs} agree; first: {ag.mismatches[:3]}"


@pytest.mark.parametrize("name", ["triton400", "bt451", "nl2008u"])
def test_byte_at_a_time_gives_the_same_result(name: str) -> None:
    data = test_data("nmea", f"{name}.log").read_bytes()
    whole = run_ours(data)
    pieces = run_ours(data, chunk=1)
    assert pieces.accepted == whole.accepted
    assert pieces.by_key == whole.by_key


if __name__ == "__main__":
    print(agreement_table(Path(sys.argv[1]) if len(sys.argv) > 1 else None))
