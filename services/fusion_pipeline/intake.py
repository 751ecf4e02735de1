"""How the sweeps reach fusion: sequence gaps per publisher, lag, and the real-time counters they make.

Scans travel latest-wins (CongestionControl.DROP), whose losses Zenoh does not count, so a lost sweep shows only
as a gap in the Velodyne driver's scan ``seq`` (consecutive per publisher). Every scan taken from the FIFO is
checked against the previous one from the same source: the gap is the sweeps that never arrived, or arrived and
overflowed the FIFO (the subscription counts those too: ``dropped`` is the larger of the two, so a sweep lost
either way is counted once). A ``seq`` at or below the previous one is a publisher that restarted: a new
baseline, not a gap; a source's first scan sets its baseline (what it published before fusion listened is not
counted). Pure bookkeeping: the service passes the host time in.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from edge.messages import RealTime


@dataclass
class SweepIntake:
    processed: int = 0  # scans taken from the FIFO and worked through (used or not)
    gaps: int = 0  # sweeps missing from the publishers' sequences
    restarts: int = 0  # a publisher's seq went back (it restarted)
    lag_s: float = 0.0  # the newest processed scan's stamp behind the host clock
    lag_max_s: float = 0.0
    _last_seq: dict[str, int] = field(default_factory=dict)

    def scan(self, source: str, seq: int, stamp_ns: int, now_ns: int) -> int:
        """A scan taken from the FIFO (``now_ns``: host wall clock); the sweeps missing before it (0 when none)."""
        self.processed += 1
        self.lag_s = max(0.0, (now_ns - stamp_ns) / 1e9)
        self.lag_max_s = max(self.lag_max_s, self.lag_s)
        last = self._last_seq.get(source)
        self._last_seq[source] = seq
        if last is None:
            return 0
        if seq <= last:
            self.restarts += 1
            return 0
        missing = seq - last - 1
        self.gaps += missing
        return missing

    def dropped(self, fifo_overflow: int) -> int:
        """Sweeps lost: the sequence gaps, at least the FIFO's overflow (which leaves a gap once the next scan
        is taken)."""
        return max(self.gaps, fifo_overflow)

    def realtime(self, received: int, fifo_overflow: int, shedding: str = "") -> RealTime:
        """The counters as health carries them (``received``: the subscription's count of scans that arrived)."""
        return RealTime(
            unit="sweeps",
            received=received,
            processed=self.processed,
            dropped=self.dropped(fifo_overflow),
            shed=0,  # fusion never sheds a sweep: detection falls behind instead (see the status)
            lag_s=round(self.lag_s, 3),
            lag_max_s=round(self.lag_max_s, 3),
            shedding=shedding,
        )
