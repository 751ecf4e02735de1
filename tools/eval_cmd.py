"""`pothole eval`: match found potholes against the simulator's truth.

    pothole eval --truth truth.json --found found.json [--json]
    pothole eval --drives N --speeds 30,40,50 [--seed S] [--pipeline fusion|mono|both] [--json] [--plots DIR]
                 [--cpus N] [--hog]

The first scores one list of found potholes (format: tools/sim/matcher.py, docs/sim.md). The second renders
N random drives per speed, plays each through the whole system with `sim play` and aggregates per pipeline
(overall, per speed, per size class, and one row per pothole); a pipeline whose service does not exist yet
reports null. `--plots DIR` also writes the PNGs of tools/sim/plots.py (needs the optional extra `plots`,
matplotlib; checked before anything runs). `--cpus N` confines every vehicle process to N CPUs (the simulator
runs on the others; N must be smaller than the CPUs available), `--hog` runs a busy loop on the vehicle's CPUs;
each drive reports how every process kept up (`realtime`) and the run a `realtime_summary`. Exit 0 when the
run completed, 2 on bad arguments.
"""

from __future__ import annotations

import argparse
import json
import logging
from typing import Any

from edge.logs import setup_logging

log = logging.getLogger("tools.eval")


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--truth", help="truth.json of a rendered drive")
    parser.add_argument("--found", help="found potholes (a JSON list)")
    parser.add_argument("--drives", type=int, default=None, help="random drives per speed")
    parser.add_argument("--speeds", default="30,40,50", help="comma list of speeds, mph")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--potholes", type=int, default=12, help="potholes per random drive")
    parser.add_argument(
        "--pipeline",
        choices=("fusion", "mono", "both"),
        default=None,
        help="score one pipeline (default: all three from one play per drive)",
    )
    parser.add_argument("--rate", type=float, default=1.0, help="sim play rate")
    parser.add_argument("--work", default=None, help="folder for rendered drives (cached by their inputs)")
    parser.add_argument(
        "--cpus",
        type=int,
        default=None,
        metavar="N",
        help="confine every vehicle process (drivers, services, tracker) to N CPUs; sim play runs on the others",
    )
    parser.add_argument(
        "--hog",
        action="store_true",
        help="run a busy-loop process per vehicle CPU beside the vehicle (a busy computer)",
    )
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument(
        "--plots",
        default=None,
        metavar="DIR",
        help="also write the plots (PNG) into DIR (needs matplotlib: the extra 'plots')",
    )


def _print(obj: dict[str, Any], as_json: bool) -> None:
    if as_json:
        print(json.dumps(obj, sort_keys=True))
        return
    for k, v in obj.items():
        print(f"{k:28s} {v}")


def _write_plots(result: dict[str, Any], folder: str) -> None:
    """The plots; a failure is logged, never loses the figures (they are printed after this)."""
    from tools.sim import plots

    try:
        for path in plots.write_plots(result, folder):
            log.info("wrote %s", path)
    except (OSError, ValueError, plots.PlotsUnavailableError) as e:
        log.error("plots into %s failed: %s", folder, e)


def run(args: argparse.Namespace) -> int:
    setup_logging("eval", str(args.log_level))
    from tools.sim import matcher, plots, truth

    if args.plots and not plots.available():
        log.error("--plots needs matplotlib: pip install 'pothole-edge[plots]'")
        return 2

    if args.truth or args.found:
        if not (args.truth and args.found):
            log.error("--truth and --found go together")
            return 2
        try:
            tr = truth.read(args.truth)
            found = matcher.read_found(args.found)
        except ValueError as e:
            log.error("%s", e)
            return 2
        res = matcher.match(tr, found)
        _print(matcher.summarise([res]), args.json)
        if args.plots:
            from tools.sim.evaluate import pothole_rows

            _write_plots({"potholes": pothole_rows(tr, found, res, pipeline="found", speed_mph=0.0)}, args.plots)
        return 0
    if args.drives is None:
        log.error("give --truth and --found, or --drives N")
        return 2
    from tools.sim.cpu_limit import CpuLimitError, vehicle_cpus
    from tools.sim.evaluate import evaluate

    try:
        speeds = [float(s) for s in args.speeds.split(",") if s.strip()]
    except ValueError:
        log.error("--speeds must be a comma list of numbers, got %r", args.speeds)
        return 2
    try:
        cpus = vehicle_cpus(args.cpus)
    except CpuLimitError as e:
        log.error("%s", e)
        return 2
    result = evaluate(args, speeds, cpus)
    if args.plots:
        _write_plots(result, args.plots)
    if args.json:
        print(json.dumps(result, sort_keys=True))
    else:
        print(json.dumps(result, indent=1, sort_keys=True))
    return 0
