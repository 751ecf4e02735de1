"""The sync loop for one target: lock, recover, enrol, connect, then claim -> read -> deliver -> mark.

Order of durability: a batch is marked delivered in the queue only after the target committed it; a sync
killed between the two delivers that batch again next time (the target upserts by UUID, so that is a
no-op). Failures: ``unavailable`` -> the batch is marked failed, a jittered exponential backoff, retried up to
``retries`` times in a row; ``refused`` -> stop (a person must act); ``rejected`` -> the batch is split in
halves until the record the target refuses is found; it is marked failed with the reason, the rest goes.
"""

from __future__ import annotations

import contextlib
import logging
import sqlite3
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from edge.queue import Queue
from tools.sync.claim import REPORTS, TRACKS, Backoff, Claims
from tools.sync.lock import LockBusyError, TargetLock
from tools.sync.progress import Progress
from tools.sync.records import read_reports, read_tracks
from tools.sync.target import Target, TargetError

log = logging.getLogger("tools.sync")

# exit codes (docs/sync.md)
EXIT_OK = 0  # everything delivered, or nothing was left to send
EXIT_REJECTED = 1  # the target refused some records (marked failed with the reason); the rest delivered
EXIT_USAGE = 2  # bad arguments, URL or config
EXIT_QUEUE = 3  # the queue cannot be opened or written
EXIT_UNAVAILABLE = 4  # the target stayed unreachable (retries exhausted); run again later
EXIT_REFUSED = 5  # authentication, permission, TLS, missing PostGIS or a newer schema: a person must act
EXIT_BUSY = 6  # another sync of this queue to this target is running
EXIT_STOPPED = 130  # SIGTERM/SIGINT: stopped between batches

REJECTED_RETRY_S = 3600.0  # a rejected record is not claimed again by this run (a new run retries it)


@dataclass
class Options:
    vehicle: str
    batch: int = 500
    lease_s: float = 120.0
    retries: int = 5
    backoff: Backoff = field(default_factory=lambda: Backoff(1.0))
    evidence: bool = True
    stop: threading.Event = field(default_factory=threading.Event)


@dataclass
class Outcome:
    target: str
    code: int = EXIT_OK
    reports: int = 0  # outbox rows delivered
    tracks: int = 0
    rejected: int = 0
    remaining_reports: int = 0
    remaining_tracks: int = 0
    error: str = ""


@dataclass
class _Group:
    keys: list[tuple[Any, ...]]
    item: Any


class _StoppedError(Exception):
    pass


def _wait(opts: Options, seconds: float) -> None:
    if opts.stop.wait(seconds):
        raise _StoppedError


def _connect(target: Target, opts: Options) -> None:
    attempt = 0
    while True:
        try:
            target.open()
            return
        except TargetError as exc:
            if exc.kind != "unavailable" or attempt >= opts.retries:
                raise
            attempt += 1
            delay = opts.backoff.delay(attempt)
            log.warning("%s (attempt %d of %d; retrying in %.1f s)", exc, attempt, opts.retries + 1, delay)
            _wait(opts, delay)


class _Pump:
    """Moves one delivery table's claimable rows to the target."""

    def __init__(
        self,
        claims: Claims,
        read: Callable[[Sequence[tuple[Any, ...]]], list[_Group]],
        deliver: Callable[[list[Any]], None],
        progress: Progress,
        what: str,
    ) -> None:
        self.claims = claims
        self.read = read
        self.deliver = deliver
        self.progress = progress
        self.what = what
        self.sent = 0
        self.rejected = 0

    def _deliver(self, groups: list[_Group]) -> None:
        keys = [k for g in groups for k in g.keys]
        try:
            self.deliver([g.item for g in groups])
        except TargetError as exc:
            if exc.kind != "rejected":
                raise
            if len(groups) == 1:
                self.claims.failed(keys, str(exc), time.time_ns() + int(REJECTED_RETRY_S * 1e9))
                self.rejected += len(keys)
                log.error("%s %s rejected by the target: %s", self.what, keys[0], exc)
                return
            mid = len(groups) // 2
            self._deliver(groups[:mid])
            self._deliver(groups[mid:])
            return
        self.claims.delivered(keys)
        self.sent += len(keys)
        self.progress.advance(len(keys))

    def run(self, opts: Options, batch: int) -> None:
        attempt = 0
        while True:
            if opts.stop.is_set():
                raise _StoppedError
            keys = self.claims.claim(batch)
            if not keys:
                return
            groups = self.read(keys)
            found = {k for g in groups for k in g.keys}
            lost = [k for k in keys if k not in found]
            if lost:  # cannot happen with the queue's foreign keys; never loop on it
                self.claims.failed(lost, "record missing from the queue", time.time_ns() + int(REJECTED_RETRY_S * 1e9))
                self.rejected += len(lost)
            try:
                self._deliver(groups)
            except TargetError as exc:
                self.claims.failed(keys, str(exc), time.time_ns())  # only those still leased
                if exc.kind != "unavailable" or attempt >= opts.retries:
                    raise
                attempt += 1
                delay = opts.backoff.delay(attempt)
                log.warning(
                    "%s: batch of %d not delivered (attempt %d of %d; retrying in %.1f s)",
                    exc,
                    len(keys),
                    attempt,
                    opts.retries + 1,
                    delay,
                )
                _wait(opts, delay)
                continue
            attempt = 0


def _report_groups(queue: Queue, vehicle: str, evidence: bool) -> Callable[[Sequence[tuple[Any, ...]]], list[_Group]]:
    def read(keys: Sequence[tuple[Any, ...]]) -> list[_Group]:
        by_uuid: dict[str, list[tuple[Any, ...]]] = {}
        for k in keys:
            by_uuid.setdefault(str(k[0]), []).append(k)
        reports = read_reports(queue.conn, list(by_uuid), vehicle, evidence=evidence)
        return [_Group(by_uuid[r.uuid], r) for r in reports]

    return read


def _track_groups(queue: Queue, vehicle: str) -> Callable[[Sequence[tuple[Any, ...]]], list[_Group]]:
    def read(keys: Sequence[tuple[Any, ...]]) -> list[_Group]:
        return [_Group([(t.track_id,)], t) for t in read_tracks(queue.conn, [int(k[0]) for k in keys], vehicle)]

    return read


def sync_target(queue: Queue, target: Target, opts: Options) -> Outcome:
    out = Outcome(target.name)
    try:
        lock = TargetLock(queue.path, target.name).acquire()
    except LockBusyError as exc:
        out.code, out.error = EXIT_BUSY, str(exc)
        log.error("%s", exc)
        return out
    reports = Claims(queue.conn, target.name, REPORTS, opts.lease_s)
    tracks = Claims(queue.conn, target.name, TRACKS, opts.lease_s)
    try:
        recovered = reports.recover() + tracks.recover()
        if recovered:
            log.info("%s: %d leased or failed rows of an earlier sync are claimable again", target.name, recovered)
        enrolled = reports.enrol() + tracks.enrol()
        if enrolled:
            log.info("%s: enrolled %d records the tracker did not queue for this target", target.name, enrolled)
        total = reports.claimable() + tracks.claimable()
        if total == 0:
            log.info("%s: nothing to send", target.name)
            return out
        _connect(target, opts)
        log.info("%s: %d to send to %s", target.name, total, target.describe())
        progress = Progress(target.name, total)
        batch = target.max_batch or opts.batch
        pumps = [
            _Pump(
                reports, _report_groups(queue, opts.vehicle, opts.evidence), target.deliver_reports, progress, "report"
            ),
            _Pump(tracks, _track_groups(queue, opts.vehicle), target.deliver_tracks, progress, "drive track"),
        ]
        try:
            for pump in pumps:
                pump.run(opts, batch)
        finally:
            out.reports, out.tracks = pumps[0].sent, pumps[1].sent
            out.rejected = pumps[0].rejected + pumps[1].rejected
            progress.finish()
        if out.rejected:
            out.code = EXIT_REJECTED
    except TargetError as exc:
        out.code = EXIT_REFUSED if exc.kind == "refused" else EXIT_UNAVAILABLE
        out.error = str(exc)
        log.error("%s", exc)
    except _StoppedError:
        out.code, out.error = EXIT_STOPPED, "stopped"
        log.warning("%s: stopped before finishing", target.name)
    except sqlite3.Error as exc:
        out.code, out.error = EXIT_QUEUE, f"queue {queue.path}: {exc}"
        log.error("%s", out.error)
    finally:
        try:
            target.close()
        finally:
            lock.release()
    with contextlib.suppress(sqlite3.Error):
        out.remaining_reports, out.remaining_tracks = reports.remaining(), tracks.remaining()
    return out
