"""`pothole list`, `pothole show UUID`, `pothole export --format geojson|csv --out F`: read-only views of
the local queue (opened read-only: they never take the writer's lock, never change delivery state)."""

from __future__ import annotations

import argparse
import csv
import json
import sys
from pathlib import Path
from typing import Any

from edge.cli.common import CliError, config_from, fail
from edge.queue import Queue, QueueError
from edge.queue.store import MEASUREMENT_FIELDS, StoredPothole

FIELDS = (
    "uuid",
    "revision",
    "status",
    "lat_deg",
    "lon_deg",
    "position_sigma_m",
    *MEASUREMENT_FIELDS,
    "observations",
    "passes_seen",
    "passes_not_seen",
    "first_seen_ns",
    "last_seen_ns",
    "updated_ns",
)


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--queue", default=None, help="queue file (default: [queue].path of the config)")
    command = parser.prog.split()[-1]
    if command == "show":
        parser.add_argument("uuid")
    elif command == "export":
        parser.add_argument("--format", choices=("geojson", "csv"), required=True)
        parser.add_argument("--out", required=True, help="output file ('-' for stdout)")
    elif command == "list":
        parser.add_argument("--status", choices=("active", "possibly_repaired"), default=None)


def _row(p: StoredPothole) -> dict[str, Any]:
    return {f: getattr(p, f) for f in FIELDS} | {"pipelines": ",".join(p.pipelines)}


def _list(q: Queue, args: argparse.Namespace) -> int:
    print(f"{'uuid':36}  {'status':17}  {'lat':>11}  {'lon':>11}  {'depth mm':>8}  {'fhwa':8}  {'obs':>4}  seen/not")
    for p in q.potholes(args.status):
        depth = f"{p.depth_max_m * 1000:.0f}" if p.depth_max_m is not None else "-"
        print(
            f"{p.uuid:36}  {p.status:17}  {p.lat_deg:11.7f}  {p.lon_deg:11.7f}  {depth:>8}  "
            f"{p.severity_fhwa or '-':8}  {p.observations:4d}  {p.passes_seen}/{p.passes_not_seen}"
        )
    return 0


def _show(q: Queue, args: argparse.Namespace) -> int:
    p = q.get(args.uuid)
    if p is None:
        return fail(f"no pothole {args.uuid} in {q.path}", 1)
    out = {
        "pothole": _row(p) | {"pipelines": p.pipelines, "outline_enu_m": p.outline_enu_m},
        "history": q.rows("measurements", p.uuid),
        "provenance": q.rows("provenance", p.uuid),
        "outbox": q.rows("outbox", p.uuid),
        "evidence": q.rows("evidence", p.uuid),
        "observations": len(q.rows("observations", p.uuid)),
    }
    print(json.dumps(out, indent=2))
    return 0


def _export(q: Queue, args: argparse.Namespace) -> int:
    rows = [_row(p) for p in q.potholes()]
    out = sys.stdout if args.out == "-" else open(Path(args.out), "w", newline="")  # noqa: SIM115
    try:
        if args.format == "csv":
            w = csv.DictWriter(out, fieldnames=[*FIELDS, "pipelines"])
            w.writeheader()
            w.writerows(rows)
        else:
            features = [
                {
                    "type": "Feature",
                    "id": r["uuid"],
                    "geometry": {"type": "Point", "coordinates": [r["lon_deg"], r["lat_deg"]]},
                    "properties": r,
                }
                for r in rows
            ]
            json.dump({"type": "FeatureCollection", "features": features}, out, indent=1)
            out.write("\n")
    finally:
        if out is not sys.stdout:
            out.close()
    if args.out != "-":
        print(f"exported {len(rows)} potholes to {args.out}", file=sys.stderr)
    return 0


def run(args: argparse.Namespace) -> int:
    try:
        cfg = config_from(args) if args.queue is None else None
    except CliError as exc:
        return fail(str(exc))
    path = args.queue or (cfg.queue.path if cfg else "")
    try:
        q = Queue(path, readonly=True)
    except QueueError as exc:
        return fail(str(exc), 1)
    try:
        handler = {"list": _list, "show": _show, "export": _export}[args.command]
        return handler(q, args)
    except OSError as exc:
        return fail(f"{args.command}: {exc}", 1)
    finally:
        q.close()
