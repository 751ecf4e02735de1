"""Framing, checksums, the epoch merger's emission, the clock tracker and PPS state, on synthetic input."""

from __future__ import annotations

from pathlib import Path

import pynmea2
import pytest

from drivers.gnss_time import ClockTracker, PpsMonitor
from drivers.nmea_framer import NmeaFramer, NmeaLineError, check_line, nmea_checksum
from drivers.nmea_stream import NmeaStream


def sentence(body: str) -> str:
    return f"${body}*{nmea_checksum(body):02X}"


RMC = sentence("GNRMC,091232.000,A,4813.0535,N,00824.8697,E,10.00,90.00,101015,,,A,V")
GGA = sentence("GNGGA,091232.000,4813.0535,N,00824.8697,E,1,12,0.7,765.8,M,47.4,M,,0000")


def test_partial_reads_nuls_missing_cr_and_garbage() -> None:
    fr = NmeaFramer()
    raw = b"\x00\x00" + RMC.encode() + b"\n" + b"\xff\xfe junk" + GGA.encode() + b"\r\n"
    out: list[str] = []
    for b in raw:
        out += fr.feed(bytes([b]))
    assert out == [RMC, GGA]
    assert fr.counts.nul_bytes == 2 and fr.counts.garbage_bytes == 6


def test_truncated_sentence_resyncs_on_dollar_and_overlong_is_dropped() -> None:
    fr = NmeaFramer()
    out = fr.feed(b"$GPGGA,030130" + RMC.encode() + b"\r\n" + b"$GP" + b"X" * 300 + b"\r\n" + GGA.encode() + b"\n")
    assert out == [RMC, GGA]
    assert fr.counts.truncated == 1 and fr.counts.overlong == 1


def test_back_to_back_sentences_without_line_end() -> None:
    assert NmeaFramer().feed((RMC + GGA + "\n").encode()) == [RMC, GGA]


def test_binary_inside_a_sentence_drops_it() -> None:
    fr = NmeaFramer()
    assert fr.feed(b"$GPGGA,12\x013456*00\r\n" + RMC.encode() + b"\n") == [RMC]
    assert fr.counts.binary == 1


def test_checksums() -> None:
    assert check_line(RMC) == RMC
    assert check_line(" " + RMC) == RMC
    with pytest.raises(NmeaLineError) as bad:
        check_line(RMC[:-2] + "00")
    assert bad.value.kind == "bad_checksum"
    bare = RMC[: RMC.rfind("*")]
    with pytest.raises(NmeaLineError) as missing:
        check_line(bare)
    assert missing.value.kind == "missing_checksum"
    assert check_line(bare, require_checksum=False) == bare


def test_stream_merges_an_epoch_and_reports_it_once() -> None:
    st = NmeaStream()
    lines = []
    for sec in range(5):
        t = f"0912{32 + sec:02d}.000"
        lines += [RMC.replace("091232.000", t), GGA.replace("091232.000", t)]
    data = "".join(check_line_fixed(x) + "\r\n" for x in lines).encode()
    epochs = st.feed(data)
    last = st.flush()
    if last is not None:
        epochs.append(last)
    assert [e.utc_ns for e in epochs] == [1444468352_000_000_000 + i * 1_000_000_000 for i in range(5)]
    e = epochs[-1]
    assert e.valid and e.mode == 3 and e.quality == "gps" and e.satellites == 12 and e.hdop == 0.7
    assert e.speed_mps == pytest.approx(10 * 1852 / 3600) and e.alt_m == 765.8
    assert e.lat_deg == pytest.approx(48 + 13.0535 / 60)


def check_line_fixed(line: str) -> str:
    body = line[1 : line.rfind("*")]
    return sentence(body)


def test_nav_status_v_is_not_void_but_status_v_is() -> None:
    assert pynmea2.parse(RMC).is_valid is False  # pynmea2 reads the NMEA 4.1 nav status; we do not
    st = NmeaStream()
    st.feed((RMC + "\n").encode())
    good = st.flush()
    assert good is not None and good.valid and good.mode == 2
    void = sentence("GPRMC,091233.000,V,4813.0535,N,00824.8697,E,0.0,0.0,101015,,,N,V")
    st.feed((void + "\n").encode())
    tail = st.flush()
    assert tail is not None and not tail.valid and tail.mode == 1


def test_clock_tracker() -> None:
    c = ClockTracker(min_samples=3)
    for i, off in enumerate([40_000_000, 42_000_000, 38_000_000]):
        assert not c.synced
        c.update(10**18 + i * 10**9 + off, 10**18 + i * 10**9)
    assert c.synced and c.offset_ns == 38_000_000 and 1_000_000 < c.jitter_ns < 3_000_000
    c.update(10**18 + 2 * 10**9, 0)
    assert not c.synced


def test_pps_states(tmp_path: Path) -> None:
    assert PpsMonitor("").state() == "not_configured"
    f = tmp_path / "assert"
    m = PpsMonitor(str(f))
    assert m.state(0.0) == "absent"
    f.write_text("1444468352.000000123#10\n")
    assert m.state(1.0) == "searching"
    f.write_text("1444468353.000000123#11\n")
    assert m.state(2.0) == "locked"
    assert m.state(5.0) == "searching"
    f.write_text("garbage#x")
    assert m.state(6.0) == "error"
