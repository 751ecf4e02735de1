"""`pothole driver KIND --name NAME`: run one sensor driver process."""

from __future__ import annotations

import argparse
import importlib

from edge.cli.common import CliError, config_from, fail
from edge.processes import DRIVERS


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("kind", choices=sorted(DRIVERS))
    parser.add_argument("--name", required=True, help="the sensor's name in the config (e.g. roof, front)")
    parser.add_argument(
        "--epoch-ns",
        type=int,
        default=None,
        help="camera file playback: UTC ns that the sidecar's first stamp is rebased to",
    )


def run(args: argparse.Namespace) -> int:
    try:
        cfg = config_from(args)
    except CliError as exc:
        return fail(str(exc))
    kind = DRIVERS[args.kind]
    table = kind.section
    sensors = getattr(cfg, table)
    if args.name not in sensors:
        return fail(f"no {table} named {args.name!r} in the config (have: {', '.join(sorted(sensors)) or 'none'})")
    try:
        module = importlib.import_module(kind.module)
    except ModuleNotFoundError as exc:
        return fail(f"driver {args.kind} is not available: {exc}")
    status: int = module.run(cfg, args.name, args)
    return status
