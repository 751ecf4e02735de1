"""`pothole sync [--to URL ...] [--queue DB] [--dry-run]`: push the local queue to the agency's database or a file.

It writes only the queue's delivery state for each target (the tracker owns the records). Without --to it
syncs every ``[[sync.targets]]`` URL of the config, or the embedded default target ``file`` (a GeoPackage
beside the queue) when the config names none. Exit codes: tools/sync/runner.py and docs/sync.md.
"""

from __future__ import annotations

import argparse
import json
import logging
import signal
from pathlib import Path
from types import FrameType

from edge.cli.common import CliError, config_from, fail, tool_logging
from edge.queue import Queue, QueueError
from edge.queue.store import DEFAULT_TARGET
from tools.sync.claim import REPORTS, TRACKS, Backoff, Claims
from tools.sync.runner import EXIT_QUEUE, EXIT_STOPPED, EXIT_USAGE, Options, Outcome, sync_target
from tools.sync.target import TargetSpec, UrlError, open_target, parse_target

log = logging.getLogger("tools.sync")


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--to",
        action="append",
        metavar="URL",
        help="postgresql://..., file:PATH.gpkg, file:PATH.geojson or 'file' (repeatable; default: the config's "
        "[[sync.targets]], else 'file')",
    )
    parser.add_argument("--queue", default=None, help="queue file (default: [queue].path of the config)")
    parser.add_argument("--vehicle", default=None, help="vehicle id recorded with each report (default: [vehicle].id)")
    parser.add_argument("--batch", type=int, default=None, help="records per transaction (default: the target's batch)")
    parser.add_argument("--lease", type=float, default=120.0, help="seconds a claimed batch stays leased (120)")
    parser.add_argument("--retries", type=int, default=5, help="retries in a row of an unreachable target (5)")
    parser.add_argument("--backoff", type=float, default=1.0, help="first retry delay in seconds, doubling, jittered")
    parser.add_argument("--merge-gate-m", type=float, default=None, help="cross-vehicle merge gate (default: config)")
    parser.add_argument("--no-evidence", action="store_true", help="do not upload the evidence JPEGs")
    parser.add_argument("--dry-run", action="store_true", help="say what would be sent; change nothing anywhere")


def _batch_for(url: str, args: argparse.Namespace, configured: dict[str, int]) -> int:
    if args.batch is not None:
        return int(args.batch)
    return configured.get(url, 500)


def _dry_run(queue_path: Path, specs: list[TargetSpec]) -> int:
    try:
        q = Queue(queue_path, readonly=True)
    except QueueError as exc:
        return fail(str(exc), EXIT_QUEUE)
    try:
        for spec in specs:
            row: dict[str, object] = {"target": spec.key, "kind": spec.kind}
            for what, kind in (("reports", REPORTS), ("drive_tracks", TRACKS)):
                c = Claims(q.conn, spec.key, kind, 0)
                row[what] = c.claimable(0) + c.pending_to_enrol()
                row[f"{what}_states"] = c.counts()
            print(json.dumps(row))
    finally:
        q.close()
    return 0


def run(args: argparse.Namespace) -> int:
    tool_logging(args, "sync")
    try:
        cfg = config_from(args)
    except CliError as exc:
        return fail(str(exc), EXIT_USAGE)
    queue_path = Path(args.queue or cfg.queue.path)
    configured = {t.url: t.batch for t in cfg.sync.targets}
    urls = args.to or list(configured) or [DEFAULT_TARGET]
    try:
        specs = [parse_target(u, queue_path) for u in urls]
    except UrlError as exc:
        return fail(str(exc), EXIT_USAGE)
    if args.batch is not None and args.batch < 1:
        return fail("--batch must be >= 1", EXIT_USAGE)
    if args.dry_run:
        return _dry_run(queue_path, specs)
    try:
        queue = Queue(queue_path)
    except QueueError as exc:
        return fail(str(exc), EXIT_QUEUE)
    gate = float(args.merge_gate_m if args.merge_gate_m is not None else cfg.sync.merge_gate_m)
    base = Options(
        vehicle=args.vehicle or cfg.vehicle.id,
        lease_s=args.lease,
        retries=max(0, args.retries),
        backoff=Backoff(max(0.0, args.backoff)),
        evidence=not args.no_evidence,
    )

    def on_signal(signum: int, _frame: FrameType | None) -> None:
        log.warning("signal %d: stopping after the current batch", signum)
        base.stop.set()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    outcomes: list[Outcome] = []
    try:
        for spec, url in zip(specs, urls, strict=True):
            if base.stop.is_set():
                break
            base.batch = _batch_for(url, args, configured)
            target = open_target(spec, merge_gate_m=gate, evidence=base.evidence)
            out = sync_target(queue, target, base)
            outcomes.append(out)
            left = out.remaining_reports + out.remaining_tracks
            log.info(
                "sync to %s: %d reports, %d drive tracks delivered; %d rejected; %d left; exit %d%s",
                spec.key,
                out.reports,
                out.tracks,
                out.rejected,
                left,
                out.code,
                f" ({out.error})" if out.error else "",
            )
    finally:
        queue.close()
    codes = [o.code for o in outcomes]
    if EXIT_STOPPED in codes or base.stop.is_set():
        return EXIT_STOPPED
    return max(codes, default=0)
