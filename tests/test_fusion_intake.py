"""Fusion's sweep intake: a sweep lost on the way is a gap in the driver's scan sequence, counted once whether it
never arrived or overflowed the FIFO; a publisher that restarts is a new baseline; lag from the stamps."""

from __future__ import annotations

import pytest

from services.fusion_pipeline.intake import SweepIntake

S = 1_000_000_000


def test_gaps_in_the_sequence_are_dropped_sweeps() -> None:
    it = SweepIntake()
    assert [it.scan("driver-velodyne-roof", q, q * S // 10, q * S // 10) for q in (5, 6, 7, 10, 11, 13)] == [
        0,
        0,
        0,
        2,
        0,
        1,
    ]
    rt = it.realtime(received=6, fifo_overflow=0)
    assert (rt.unit, rt.received, rt.processed, rt.dropped, rt.shed) == ("sweeps", 6, 6, 3, 0)


def test_a_fifo_overflow_is_counted_once() -> None:
    """Two scans overflowed the FIFO (seq 3, 4): before the next one is taken they are the subscription's count,
    after it also a gap; never both."""
    it = SweepIntake()
    it.scan("a", 1, 0, 0)
    it.scan("a", 2, 0, 0)
    assert it.dropped(fifo_overflow=2) == 2
    it.scan("a", 5, 0, 0)
    assert it.dropped(fifo_overflow=2) == 2
    it.scan("a", 7, 0, 0)  # and one lost on the way
    assert it.dropped(fifo_overflow=2) == 3


def test_a_restarted_publisher_and_a_second_source_are_not_gaps() -> None:
    it = SweepIntake()
    for q in (100, 101, 0, 1):
        it.scan("a", q, 0, 0)
    it.scan("b", 40, 0, 0)  # its first scan: the baseline, whatever it published before fusion listened
    it.scan("b", 41, 0, 0)
    assert it.gaps == 0 and it.restarts == 1 and it.processed == 6


def test_lag_is_the_newest_stamp_behind_the_host_clock() -> None:
    it = SweepIntake()
    it.scan("a", 0, 10 * S, 10 * S + 2 * S)
    it.scan("a", 1, 11 * S, 11 * S + S // 2)
    rt = it.realtime(received=2, fifo_overflow=0, shedding="x")
    assert rt.lag_s == pytest.approx(0.5) and rt.lag_max_s == pytest.approx(2.0) and rt.shedding == "x"
