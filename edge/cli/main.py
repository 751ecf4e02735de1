"""`pothole`: the one console script.

Each subcommand lives in its own module, named in :data:`COMMANDS`, which exposes
``configure(parser: argparse.ArgumentParser) -> None`` and ``run(args: argparse.Namespace) -> int``.
Modules are imported only when their command runs, so ``pothole --help`` stays fast. Every command
takes ``--config FILE``; data goes to stdout, logs to stderr.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence
from typing import Protocol, cast

# command -> (module, one-line help). Add a line here for a new command.
COMMANDS: dict[str, tuple[str, str]] = {
    "config": ("edge.cli.cmd_config", "check or show a vehicle config"),
    "driver": ("edge.cli.cmd_driver", "run a sensor driver (camera, velodyne, gps, can)"),
    "service": ("edge.cli.cmd_service", "run an analysis service (detector, fusion, mono, tracker)"),
    "health": ("edge.cli.cmd_health", "live table of every process's health and liveliness"),
    "echo": ("edge.cli.cmd_echo", "print decoded messages on a key expression as JSON lines"),
    "bench": ("edge.cli.cmd_bench", "run the registered benchmarks"),
    "demo": ("edge.cli.cmd_demo", "run the simulated vehicle end to end and print the report"),
}


class CommandModule(Protocol):
    def configure(self, parser: argparse.ArgumentParser) -> None: ...

    def run(self, args: argparse.Namespace) -> int: ...


def _common() -> argparse.ArgumentParser:
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument(
        "--config",
        metavar="FILE",
        default=None,
        help="vehicle config (TOML); the shipped simulated vehicle when not given",
    )
    common.add_argument("--log-level", default="INFO", help="DEBUG, INFO, WARNING, ERROR")
    return common


def build_parser(command: str | None = None) -> tuple[argparse.ArgumentParser, CommandModule | None]:
    """The top-level parser; only ``command``'s module is imported and configured."""
    parser = argparse.ArgumentParser(prog="pothole", description="Pothole Edge: find, measure and queue potholes")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    module: CommandModule | None = None
    for name, (modname, help_text) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, parents=[_common()], description=help_text)
        if name == command:
            module = cast(CommandModule, importlib.import_module(modname))
            module.configure(p)
    return parser, module


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    command = next((a for a in argv if not a.startswith("-")), None)
    parser, module = build_parser(command if command in COMMANDS else None)
    args = parser.parse_args(argv)
    if module is None:  # pragma: no cover - argparse exits first
        parser.error(f"unknown command {args.command!r}")
    return module.run(args)


if __name__ == "__main__":
    sys.exit(main())
