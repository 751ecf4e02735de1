"""`pothole service KIND`: run one analysis service process."""

from __future__ import annotations

import argparse
import importlib

from edge.cli.common import CliError, config_from, fail
from edge.processes import SERVICES


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("kind", choices=sorted(SERVICES))
    parser.add_argument("--queue", default=None, help="tracker: queue file (default: [queue].path)")


def run(args: argparse.Namespace) -> int:
    try:
        cfg = config_from(args)
    except CliError as exc:
        return fail(str(exc))
    try:
        module = importlib.import_module(SERVICES[args.kind].module)
    except ModuleNotFoundError as exc:
        return fail(f"service {args.kind} is not available: {exc}")
    status: int = module.run(cfg, args)
    return status
