"""The camera services' frame ledger: what reached the service, what it worked through, what it shed on purpose
(by design: a rate limit, every k-th frame; or because it was busy: latest-wins), what was lost upstream, its
lag, and the one line that says what it sheds now and why. Pure: the caller passes the counts and the clock.

A camera service takes its frames latest-wins from a subscription (edge/bus.py): frames that arrive while it
works replace older ones in a small ring. It sees the sequence numbers of the frames it takes out (``seen``) and
the subscription counts every frame that reached the process (``arrived``: received minus those still waiting),
so the frames missing from the sequence split into those that arrived and were overwritten (its own shedding:
busy) and those that never arrived (lost upstream: ``dropped``). Every frame taken out is classified exactly
once: processed, or shed ``paced`` (left out by design) or ``busy`` (a newer one was taken instead), so
received = processed + shed always holds; a frame that fails to decode counts as processed (worked through, the
error is in health).
"""

from __future__ import annotations

from collections import deque
from typing import Literal

from edge.messages.health import HealthState, RealTime

ShedReason = Literal["paced", "busy"]
BEHIND_FRACTION = 0.2  # busy shedding of more than this share of the recent frames: the service is behind
WINDOW = 90  # frames (by sequence number) over which "now" is judged: 3 s of a 30 FPS camera


def one_in(n: float) -> str:
    """'3' for 3.0, '1.5' for 1.46: the N of "taking 1 frame in N"."""
    r = round(n, 1)
    return f"{r:.0f}" if abs(r - round(r)) < 0.05 else f"{r:.1f}"


class FrameLedger:
    """Counts of one service's camera frames since it started, and over its last ``window`` frames."""

    def __init__(self, unit: str = "frames", window: int = WINDOW) -> None:
        self.unit = unit
        self.seen = 0
        self.processed = 0
        self.paced = 0
        self.busy = 0
        self.gaps = 0  # frames missing from the sequence between frames seen
        self.overwritten = 0  # of those, frames that arrived and were replaced in the ring (busy shedding)
        self.last_seq: int | None = None
        self.lag_s = 0.0
        self.lag_max_s = 0.0
        # per frame slot (by sequence number): "p" processed, "r" shed by design, "b" shed busy, "l" lost upstream
        self.recent: deque[str] = deque(maxlen=window)

    def saw(self, seqs: list[int], arrived: int) -> None:
        """Frames taken out of the subscription at once (oldest first); ``arrived``: the frames that reached the
        process so far and are no longer waiting in it (these included). A sequence number that goes back is a
        restarted driver (no gap)."""
        self.seen += len(seqs)
        new_over = max(0, arrived - self.seen - self.overwritten)
        self.overwritten += new_over
        cap = self.recent.maxlen or 1
        for seq in seqs:
            if self.last_seq is not None and seq > self.last_seq + 1:
                gap = seq - self.last_seq - 1
                self.gaps += gap
                busy = min(gap, new_over)
                new_over -= busy
                self.recent.extend("b" * min(busy, cap))
                self.recent.extend("l" * min(gap - busy, cap))
            self.last_seq = seq

    def took(self, stamp_ns: int, now_ns: int) -> None:
        """The frame last seen was worked through; its stamp ``stamp_ns`` is this far behind the host clock."""
        self.processed += 1
        self.recent.append("p")
        self.lag_s = (now_ns - stamp_ns) / 1e9
        self.lag_max_s = max(self.lag_max_s, self.lag_s)

    def shed(self, reason: ShedReason) -> None:
        """The frame last seen was left out: ``paced`` by design (a rate limit), ``busy`` (a newer one taken)."""
        if reason == "paced":
            self.paced += 1
            self.recent.append("r")
        else:
            self.busy += 1
            self.recent.append("b")

    @property
    def dropped(self) -> int:
        """Frames missing from the sequence that never reached the process."""
        return max(0, self.gaps - self.overwritten)

    def behind(self) -> bool:
        """Is the service shedding frames because it is busy (more than BEHIND_FRACTION of the recent ones)?"""
        n = len(self.recent)
        return n > 0 and self.recent.count("b") > BEHIND_FRACTION * n

    def shedding(self, ms_per_frame: float, by_design: str) -> str:
        """What is shed now and why ("" when nothing): "taking 1 frame in 3: 180 ms per frame" when busy,
        "taking 1 frame in 2 (<by_design>)" when only the design rate leaves frames out."""
        reached = len(self.recent) - self.recent.count("l")
        taken = self.recent.count("p")
        if reached == 0 or taken == reached:
            return ""
        n = one_in(reached / taken) if taken else f"more than {reached}"
        if self.behind():
            return f"taking 1 frame in {n}: {ms_per_frame:.0f} ms per frame"
        return f"taking 1 frame in {n} ({by_design})" if by_design else f"taking 1 frame in {n}"

    def realtime(self, arrived: int, shedding: str) -> RealTime:
        """The counters as health's RealTime; ``arrived``: every frame that reached the process so far, less those
        still waiting in the subscription while it runs (read the subscription's received count before its
        pending count, so it never overshoots), all of them at the end (never processed, they count as shed)."""
        # frames that arrived after the last one taken out and were never taken (waiting at stop, or replaced by
        # newer ones there): shed, and no part of the gaps between frames seen (so not set against the lost ones)
        trailing = max(0, arrived - self.seen - self.overwritten)
        return RealTime(
            unit=self.unit,
            received=self.seen + self.overwritten + trailing,  # = arrived, unless a frame came in while counting
            processed=self.processed,
            dropped=self.dropped,
            shed=self.paced + self.busy + self.overwritten + trailing,
            lag_s=round(self.lag_s, 4),
            lag_max_s=round(self.lag_max_s, 4),
            shedding=shedding,
        )


IDLE_S = 2.0  # no frame for this long: nothing is being shed now (the camera stopped or is reconnecting)


def service_state(ledger: FrameLedger, idle_s: float, text: str, hint: str = "") -> tuple[HealthState, str]:
    """A camera service's health state and status: ok while idle (no frame for IDLE_S) or keeping up, degraded
    while shedding because it is busy (``hint``: what the operator can do about it)."""
    if idle_s > IDLE_S:
        return "ok", f"{text}; no frame for {idle_s:.0f} s"
    if ledger.behind():
        return "degraded", f"cannot keep up with the camera: {text}" + (f"; {hint}" if hint else "")
    return "ok", text
