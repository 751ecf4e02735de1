"""`pothole replay pcap|nmea|can FILE ...`: recorded input back into the real interfaces."""

from __future__ import annotations

import argparse
import importlib

# format -> module exposing main(argv: list[str]) -> int
REPLAYS: dict[str, str] = {
    "pcap": "tools.replay_pcap",
    "nmea": "tools.replay_nmea",
    "can": "tools.replay_can",
}


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("format", choices=sorted(REPLAYS))
    parser.add_argument("rest", nargs=argparse.REMAINDER, help="FILE and the format's options (see --help of each)")


def run(args: argparse.Namespace) -> int:
    module = importlib.import_module(REPLAYS[args.format])
    status: int = module.main(list(args.rest))
    return status
