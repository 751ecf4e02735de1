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
    "bench": ("tools.bench.cli", "run the registered benchmarks"),
    "measure": ("tools.measure", "measure potholes in a point cloud file (3D-profile method)"),
    "replay": ("edge.cli.cmd_replay", "replay a recording (pcap, nmea, can) into the real interfaces"),
    "demo": ("tools.demo_cmd", "run the simulated vehicle end to end and print the report"),
    "sim": ("tools.sim.cli", "render and play simulated drives"),
    "eval": ("tools.eval_cmd", "match found potholes against the simulator's truth"),
    "install-systemd": ("tools.install_systemd", "write the systemd units, sysusers and tmpfiles entries"),
    "list": ("tools.queue_cmds", "list the potholes in the local queue (read-only)"),
    "show": ("tools.queue_cmds", "show one queued pothole with its history, provenance and delivery state"),
    "export": ("tools.queue_cmds", "export the queue as GeoJSON or CSV (read-only)"),
    "model": ("tools.model_eval", "evaluate a detector model on a YOLO-labelled folder"),
    "sync": ("tools.sync.cli", "push the queue to the agency's database or a file"),
    "calibrate": (
        "tools.calibrate",
        "calibrate the LiDAR-camera extrinsic, the LiDAR mount from flat road, or camera intrinsics",
    ),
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


_GLOBAL_OPTIONS = ("--config", "--log-level")


def split_global_options(argv: list[str]) -> tuple[list[str], dict[str, str]]:
    """Take ``--config FILE`` and ``--log-level L`` from anywhere in argv (nested subcommands included)."""
    rest: list[str] = []
    found: dict[str, str] = {}
    i = 0
    while i < len(argv):
        a = argv[i]
        name, eq, value = a.partition("=")
        if name in _GLOBAL_OPTIONS and eq:
            found[name] = value
        elif a in _GLOBAL_OPTIONS and i + 1 < len(argv):
            found[a] = argv[i + 1]
            i += 1
        else:
            rest.append(a)
        i += 1
    return rest, found


def main(argv: Sequence[str] | None = None) -> int:
    argv, options = split_global_options(list(sys.argv[1:] if argv is None else argv))
    command = next((a for a in argv if not a.startswith("-")), None)
    parser, module = build_parser(command if command in COMMANDS else None)
    args = parser.parse_args(argv)
    args.config = options.get("--config", args.config)
    args.log_level = options.get("--log-level", args.log_level)
    if module is None:  # pragma: no cover - argparse exits first
        parser.error(f"unknown command {args.command!r}")
    return module.run(args)


if __name__ == "__main__":
    sys.exit(main())
