"""Helpers shared by the CLI commands."""

from __future__ import annotations

import argparse
import sys

from edge.config import Config, ConfigError, load_config
from edge.logs import setup_logging


class CliError(Exception):
    """A problem the user can fix; printed to stderr, exit status 2."""


def config_from(args: argparse.Namespace) -> Config:
    """The config named by --config (a missing file is an error), else the shipped simulated vehicle."""
    try:
        return load_config(args.config)
    except ConfigError as exc:
        raise CliError(str(exc)) from None


def tool_logging(args: argparse.Namespace, name: str) -> None:
    setup_logging(name, getattr(args, "log_level", "INFO"))


def fail(message: str, status: int = 2) -> int:
    print(f"pothole: {message}", file=sys.stderr)
    return status
