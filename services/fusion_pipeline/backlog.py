"""The detection jobs the per-sweep path has scheduled and detection has not yet run: a queue with rules.

The service's detection worker takes them a batch at a time (:meth:`Backlog.take`); pure bookkeeping (no thread,
no clock: the service holds its lock around every call):

* **catching up**: the jobs of consecutive sweeps are run as one per band over the whole stretch they cover
  (up to ``catch_up_m`` of road), so a worker that fell behind examines each metre once instead of in windows
  that overlap 3.6 times;
* **stale provisional jobs are shed**: a provisional job whose pothole has since reached the final line (the
  vehicle drove ``stale_m`` = provisional_x_m - final_x_m beyond it) would warn of what the final band is about to
  measure; it is left out and counted (``shed``), and so are all provisional jobs at stop;
* **a hard cap**: when the oldest pending job lies more than ``limit_m`` of road behind the newest sweep, the
  oldest jobs are dropped and counted (``overrun`` jobs, ``overrun_m`` metres of final band never examined): the
  map must keep every tile a pending job needs (:meth:`Backlog.hold`), so memory grows with the backlog;
* **coverage marks** travel with the jobs and come out with the batch that completes them, so a watermark is
  published only once everything before it is done.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

from services.fusion_pipeline.pipeline import Accumulated, BandJob, Mark


@dataclass
class Batch:
    """What the worker runs next: merged jobs (provisional first: a pothole crosses that line first), then the
    coverage mark they complete."""

    jobs: list[BandJob]
    mark: Mark | None
    sweeps: int  # how many sweeps' jobs it holds
    shed: int = 0  # provisional jobs left out of it


@dataclass
class BacklogCounters:
    jobs: int = 0  # scheduled
    batches: int = 0  # taken
    merged: int = 0  # jobs run as part of a longer one
    shed: int = 0  # provisional jobs left out (stale, or at stop)
    overrun: int = 0  # jobs dropped at the cap
    overrun_m: float = 0.0  # final band never examined because of it


@dataclass
class _Entry:
    jobs: list[BandJob]
    mark: Mark | None
    t_ref_ns: int
    distance_m: float


@dataclass
class Backlog:
    limit_m: float = 200.0
    catch_up_m: float = 8.0
    stale_m: float = 8.5
    counters: BacklogCounters = field(default_factory=BacklogCounters)
    _q: deque[_Entry] = field(default_factory=deque)
    _active: Batch | None = None  # taken, not yet done
    newest: tuple[int, float] | None = None  # (t_ref_ns, distance_m) of the newest sweep accumulated

    def push(self, acc: Accumulated) -> int:
        """A sweep's jobs and mark in; how many jobs the cap dropped to make room."""
        self.newest = (acc.t_ref_ns, acc.distance_m)
        self.counters.jobs += len(acc.jobs)
        self._q.append(_Entry(list(acc.jobs), acc.mark, acc.t_ref_ns, acc.distance_m))
        dropped = 0
        while len(self._q) > 1 and acc.distance_m - self._q[0].distance_m > self.limit_m:
            e = self._q.popleft()  # its road is never examined; its mark stays true ("or never will be") ...
            dropped += len(e.jobs)
            self.counters.overrun_m += sum(j.travelled_m for j in e.jobs if j.band == "final")
            if self._q[0].mark is None:
                self._q[0].mark = e.mark  # ... and goes out with the next sweep's
        self.counters.overrun += dropped
        return dropped

    def take(self, at_stop: bool = False) -> Batch | None:
        """The next batch: the oldest sweeps' jobs merged per band, up to ``catch_up_m`` of final-band road (at
        least one sweep); None when nothing is pending. It stays pending (:meth:`hold`) until :meth:`done`."""
        if not self._q:
            return None
        newest_m = self.newest[1] if self.newest is not None else 0.0
        finals: list[BandJob] = []
        provisional: list[BandJob] = []
        mark: Mark | None = None
        sweeps = shed = 0
        while self._q:
            e = self._q[0]
            f_m = sum(j.travelled_m for j in e.jobs if j.band == "final")
            if sweeps and sum(j.travelled_m for j in finals) + f_m > self.catch_up_m:
                break
            self._q.popleft()
            sweeps += 1
            for j in e.jobs:
                if j.band == "final":
                    finals.append(j)
                elif at_stop or newest_m - j.distance_m > self.stale_m:
                    shed += 1
                else:
                    provisional.append(j)
            if e.mark is not None:
                mark = e.mark
        jobs = [self._merge(js) for js in (provisional, finals) if js]
        self.counters.batches += 1
        self.counters.shed += shed
        self.counters.merged += len(provisional) + len(finals) - len(jobs)
        self._active = Batch(list(jobs), mark, sweeps, shed)
        return Batch(jobs, mark, sweeps, shed)

    @staticmethod
    def _merge(jobs: list[BandJob]) -> BandJob:
        """Several jobs of one band as one: the newest, over the road all of them cover."""
        if len(jobs) == 1:
            return jobs[0]
        return jobs[-1].merged(sum(j.travelled_m for j in jobs))

    def job_done(self) -> None:
        """The first job of the batch taken last has been run (the map need not hold its road any more)."""
        if self._active is not None and self._active.jobs:
            self._active.jobs.pop(0)

    def done(self) -> None:
        """The batch taken last has been run."""
        self._active = None

    def _oldest(self) -> BandJob | None:
        if self._active is not None and self._active.jobs:
            return min(self._active.jobs, key=lambda j: j.distance_m - j.travelled_m)
        for e in self._q:
            if e.jobs:
                return e.jobs[0]
        return None

    def hold(self) -> tuple[float, float, int] | None:
        """(x, y, sweep stamp) of the oldest pending job: the map keeps the tiles around it and newer ones."""
        j = self._oldest()
        return (j.pose[0], j.pose[1], j.sweep_stamp_ns) if j is not None else None

    def behind(self) -> tuple[float, float]:
        """(seconds, metres) the oldest pending job lies behind the newest sweep (0, 0 when none is pending)."""
        j = self._oldest()
        if j is None or self.newest is None:
            return 0.0, 0.0
        return max(0.0, (self.newest[0] - j.t_ref_ns) / 1e9), max(0.0, self.newest[1] - j.distance_m)

    def pending(self) -> int:
        """Jobs not yet run (the batch being run included)."""
        n = sum(len(e.jobs) for e in self._q)
        return n + (len(self._active.jobs) if self._active is not None else 0)

    def __len__(self) -> int:
        return len(self._q)
