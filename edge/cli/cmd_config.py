"""`pothole config check FILE` and `pothole config show`."""

from __future__ import annotations

import argparse
import sys

from edge.config import ConfigError, load_config, to_toml


def configure(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="action", required=True, metavar="ACTION")
    check = sub.add_parser("check", help="report every problem of a config file (exit 2 when invalid)")
    check.add_argument("file", nargs="?", default=None, help="config file (default: --config, else the shipped one)")
    sub.add_parser("show", help="print the effective config as TOML")


def run(args: argparse.Namespace) -> int:
    path = getattr(args, "file", None) or args.config
    try:
        cfg = load_config(path)
    except ConfigError as exc:
        for p in exc.problems:
            print(f"{exc.source}: {p}", file=sys.stderr)
        print(f"{exc.source}: {len(exc.problems)} problem(s)", file=sys.stderr)
        return 2
    if args.action == "check":
        print(f"{path or 'shipped simulated vehicle'}: valid", file=sys.stderr)
        return 0
    sys.stdout.write(to_toml(cfg))
    return 0
