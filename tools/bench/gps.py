"""Benchmark: NMEA sentences/s through framer + checksum + pynmea2 + epoch merge, against bare
pynmea2.parse of the same lines (the floor: parsing alone)."""

from __future__ import annotations

from pathlib import Path

import pynmea2

from drivers.nmea_stream import NmeaStream
from tools.bench.registry import BenchReport, measure, register, stats

_LOG = Path(__file__).resolve().parents[3] / "shared" / "data" / "nmea" / "ublox-neo-m9n-nmea.log"


def _sample() -> bytes:
    if _LOG.exists():
        return b"".join(ln for ln in _LOG.read_bytes().splitlines(keepends=True) if ln.startswith(b"$"))
    body = "GNRMC,091232.000,A,4813.0535,N,00824.8697,E,0.00,0.00,101015,,,A,V"
    cs = 0
    for ch in body.encode():
        cs ^= ch
    return f"${body}*{cs:02X}\r\n".encode() * 1000


@register("gps.nmea_pipeline")
def bench_pipeline() -> BenchReport:
    data = _sample()
    lines = [ln.decode().strip() for ln in data.splitlines() if ln.strip()]
    n = len(lines)

    def ours() -> None:
        NmeaStream().feed(data)

    def bare() -> None:
        for ln in lines:
            pynmea2.parse(ln)

    m = measure(ours, repeat=10)
    b = measure(bare, repeat=10)
    rate = stats([n / m.median])
    base_rate = stats([n / b.median])
    return BenchReport(
        name="gps.nmea_pipeline",
        what=f"seconds for {n} sentences (u-blox M9N log): framer+checksum+pynmea2+merge",
        measured=m,
        baseline_name="bare pynmea2.parse of the same lines",
        baseline=b,
        figures={"sentences": n, "sentences_per_s": rate.median, "baseline_sentences_per_s": base_rate.median},
    )
