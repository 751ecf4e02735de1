"""`pothole health`: a live table of every process's health and liveliness.

Each row: alive, state, device, input and output rates, the real-time counters a process reports (RealTime:
received / processed / dropped / shed and lag, in its own unit) and errors; under a ``degraded`` or ``error`` row
the reason (the process's status, and what it sheds). ``--json`` gives the same per process (``reason``,
``realtime``), ``--once`` one table.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from typing import Any

import msgspec

from edge import keys
from edge.bus import Bus
from edge.cli.common import CliError, config_from, fail, tool_logging
from edge.config import process_names
from edge.messages import Health, RealTime

TROUBLED = ("degraded", "error")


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
            "reason": reason(h) if h else "",
            "device": h.device_state if h else "",
            "inputs": h.input_rates if h else {},
            "outputs": h.output_rates if h else {},
            "realtime": msgspec.structs.asdict(h.realtime) if h and h.realtime else None,
            "errors": h.errors if h else {},
            "last_error": h.last_error if h else "",
            "status": h.status if h else "",
            "pid": h.pid if h else None,
            "uptime_s": h.uptime_s if h else None,
        }
    return rows


def reason(h: Health) -> str:
    """Why a process is degraded or in error: its status, what it sheds (when the status does not say), else its
    last error; "" for a process that is fine."""
    if h.state not in TROUBLED:
        return ""
    parts = [h.status] if h.status else []
    shedding = h.realtime.shedding if h.realtime is not None else ""
    if shedding and shedding not in h.status:
        parts.append(f"shedding: {shedding}")
    if not parts and h.last_error:
        parts.append(f"last error: {h.last_error}")
    return "; ".join(parts) or "(no reason given)"


def _realtime(rt: dict[str, Any] | None) -> tuple[str, str, str, str, str]:
    """The received, processed, dropped, shed and lag cells of a row."""
    if rt is None:
        return "-", "-", "-", "-", "-"
    r = RealTime(**rt)
    return str(r.received), str(r.processed), str(r.dropped), str(r.shed), f"{r.lag_s:.2f}s"


def _rates(d: dict[str, float]) -> str:
    return " ".join(f"{k}={v:g}/s" for k, v in d.items()) or "-"


def format_table(rows: dict[str, dict[str, Any]]) -> str:
    header = (
        f"{'process':<24} {'alive':<5} {'state':<9} {'device':<14} {'in':<28} {'out':<24} "
        f"{'recv':>8} {'proc':>8} {'drop':>6} {'shed':>6} {'lag':>7} errors"
    )
    lines = [header, "-" * len(header)]
    for proc, r in rows.items():
        errs = " ".join(f"{k}={v}" for k, v in r["errors"].items()) or "-"
        recv, done, drop, shed, lag = _realtime(r.get("realtime"))
        lines.append(
            f"{proc:<24} {'yes' if r['alive'] else 'no':<5} {r['state']:<9} {r['device'][:14]:<14} "
            f"{_rates(r['inputs'])[:28]:<28} {_rates(r['outputs'])[:24]:<24} "
            f"{recv:>8} {done:>8} {drop:>6} {shed:>6} {lag:>7} {errs}"
        )
        if r.get("reason"):
            lines.append(f"{'':<24} {r['state']}: {r['reason']}")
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
