"""The pipelines' coverage watermarks: how far along the road each running pipeline has finished looking.

A pipeline publishes ``Coverage`` (edge/messages/analysis.py) on the publisher QoS of its observations, so a
watermark reaches the tracker after every observation published before it: every pothole the vehicle had passed
by the watermark's stamp has had its final observation delivered, or never will. A pipeline is *running* once it
has published one. The tracker decides a pass (closes a track, judges a known pothole "not seen") only once every
running pipeline's watermark is at or past the data time of that pass, so a pipeline that runs late delays its
records instead of splitting them.

A pipeline whose watermark stops advancing (stopped, hung, hopelessly behind) must not hold the tracks forever:
one whose watermark lies more than ``timeout_s`` of data time behind the tracker's now is no longer waited for
(*stale*) until it catches up again. Pure: data time in, no clock, no bus.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["CoverageWatermarks", "Transition"]


@dataclass(frozen=True)
class Transition:
    """A pipeline given up on (``stale``) or waited for again (not ``stale``), ``behind_s`` behind the tracker."""

    pipeline: str
    stale: bool
    behind_s: float


class CoverageWatermarks:
    """The newest watermark of each running pipeline, and which of them are waited for at a given data time."""

    def __init__(self, timeout_s: float) -> None:
        if not timeout_s > 0:
            raise ValueError(f"coverage timeout must be > 0 s, got {timeout_s}")
        self.timeout_ns = int(timeout_s * 1e9)
        self.marks: dict[str, int] = {}  # pipeline -> newest watermark stamp (data time, ns)
        self.stale: set[str] = set()  # as of the last transitions() call
        self.timeouts = 0  # how many times a pipeline was given up on

    def update(self, pipeline: str, stamp_ns: int) -> None:
        """A watermark of ``pipeline``; it never goes back (a late duplicate cannot undo what was covered)."""
        old = self.marks.get(pipeline)
        self.marks[pipeline] = stamp_ns if old is None else max(old, stamp_ns)

    def waited_for(self, now_ns: int) -> dict[str, int]:
        """The running pipelines' watermarks that are at most the timeout behind ``now_ns``."""
        return {p: w for p, w in self.marks.items() if now_ns - w <= self.timeout_ns}

    def covers(self, t_ns: int, now_ns: int) -> bool:
        """Whether every pipeline waited for at ``now_ns`` has finished looking at the road passed by ``t_ns``
        (True when none is running)."""
        return all(w >= t_ns for w in self.waited_for(now_ns).values())

    def behind_s(self, pipeline: str, now_ns: int) -> float:
        return (now_ns - self.marks[pipeline]) / 1e9

    def transitions(self, now_ns: int) -> list[Transition]:
        """The pipelines that became stale, or caught up again, since the last call (sorted by name)."""
        stale = {p for p, w in self.marks.items() if now_ns - w > self.timeout_ns}
        out = [Transition(p, True, self.behind_s(p, now_ns)) for p in sorted(stale - self.stale)]
        out += [Transition(p, False, self.behind_s(p, now_ns)) for p in sorted(self.stale - stale)]
        self.timeouts += len(stale - self.stale)
        self.stale = stale
        return out

    def stale_report(self, now_ns: int) -> str:
        """What health says while pipelines are given up on ("" when none is)."""
        return "; ".join(
            f"coverage of {p} {self.behind_s(p, now_ns):.1f} s behind: no longer waited for" for p in sorted(self.stale)
        )
