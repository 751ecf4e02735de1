"""`pothole health`: a live table of every process's health and liveliness."""

from __future__ import annotations

import argparse
import json
import sys
import time
from typing import Any

from edge import keys
from edge.bus import Bus
from edge.cli.common import CliError, config_from, fail, tool_logging
from edge.config import process_names
from edge.messages import Health


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--once", action="store_true", help="print one table and exit")
    parser.add_argument("--json", action="store_true", help="print one JSON object and exit")
    parser.add_argument("--wait", type=float, default=1.5, help="seconds to gather health before printing")


def gather(bus: Bus, expected: list[str], wait_s: float) -> dict[str, dict[str, Any]]:
    """The health and liveliness of every expected process and of any other that answers."""
    sub = bus.subscribe(keys.all_health(bus.vehicle), Health, latest=False, depth=1000)
    latest: dict[str, Health] = {}
    deadline = time.monotonic() + wait_s
    while time.monotonic() < deadline:
        item = sub.recv(timeout=max(0.0, deadline - time.monotonic()))
        if item is not None:
            latest[item.msg.process] = item.msg
    alive = {keys.process_of_liveliness(k) for k in bus.alive(keys.all_liveliness(bus.vehicle))}
    sub.close()
    rows: dict[str, dict[str, Any]] = {}
    for proc in sorted(set(expected) | set(latest) | alive):
        h = latest.get(proc)
        rows[proc] = {
            "alive": proc in alive,
            "state": h.state if h else ("no health" if proc in alive else "down"),
            "device": h.device_state if h else "",
            "inputs": h.input_rates if h else {},
            "outputs": h.output_rates if h else {},
            "errors": h.errors if h else {},
            "last_error": h.last_error if h else "",
            "status": h.status if h else "",
            "pid": h.pid if h else None,
            "uptime_s": h.uptime_s if h else None,
        }
    return rows


def _rates(d: dict[str, float]) -> str:
    return " ".join(f"{k}={v:g}/s" for k, v in d.items()) or "-"


def format_table(rows: dict[str, dict[str, Any]]) -> str:
    header = f"{'process':<24} {'alive':<5} {'state':<9} {'device':<14} {'in':<28} {'out':<24} errors"
    lines = [header, "-" * len(header)]
    for proc, r in rows.items():
        errs = " ".join(f"{k}={v}" for k, v in r["errors"].items()) or "-"
        lines.append(
            f"{proc:<24} {'yes' if r['alive'] else 'no':<5} {r['state']:<9} {r['device'][:14]:<14} "
            f"{_rates(r['inputs'])[:28]:<28} {_rates(r['outputs'])[:24]:<24} {errs}"
        )
        if r["last_error"]:
            lines.append(f"{'':<24} last error: {r['last_error']}")
    return "\n".join(lines) + "\n"


def run(args: argparse.Namespace) -> int:
    tool_logging(args, "health")
    try:
        cfg = config_from(args)
    except CliError as exc:
        return fail(str(exc))
    expected = process_names(cfg)
    with Bus(cfg, None) as bus:
        if args.json:
            print(json.dumps({"vehicle": cfg.vehicle.id, "processes": gather(bus, expected, args.wait)}))
            return 0
        if args.once:
            sys.stdout.write(format_table(gather(bus, expected, args.wait)))
            return 0
        try:
            while True:
                table = format_table(gather(bus, expected, 1.0))
                if sys.stdout.isatty():
                    sys.stdout.write("\x1b[2J\x1b[H")
                sys.stdout.write(time.strftime("%H:%M:%S ") + cfg.vehicle.id + "\n" + table)
                sys.stdout.flush()
        except (KeyboardInterrupt, BrokenPipeError):
            return 0
