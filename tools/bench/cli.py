"""`pothole bench [--json] [NAME...] [--exclude NAME...]`: every registered benchmark, each beside its baseline.

The JSON holds ``benchmarks`` (each report's dict, with ``wall_s``, or ``error`` when it raised), ``wall_s``
and where it ran: ``cores``, ``machine``, ``python``, ``commit``, ``started_utc``. Non-finite numbers (a ratio
over a zero baseline) are written as null, so the output is strict JSON. Exit 0 whenever the run completed.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import logging
import math
import os
import platform
import subprocess
import sys
import time
import traceback
from pathlib import Path
from typing import Any

from edge.cli.common import tool_logging
from tools.bench.registry import all_benchmarks

log = logging.getLogger("tools.bench")


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("names", nargs="*", help="benchmark names or prefixes (default: all)")
    parser.add_argument("--json", action="store_true", help="one JSON object on stdout")
    parser.add_argument("--list", action="store_true", help="list the registered benchmarks")
    parser.add_argument(
        "--exclude", nargs="*", default=[], metavar="NAME", help="leave out these benchmark names or prefixes"
    )


def _finite(obj: Any) -> Any:
    """``obj`` with every non-finite float replaced by None (strict JSON)."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_finite(v) for v in obj]
    return obj


def _commit() -> str | None:
    try:
        out = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"],
            cwd=Path(__file__).resolve().parents[2],
            capture_output=True,
            text=True,
            timeout=10,
            check=False,
        )
    except (OSError, subprocess.TimeoutExpired):
        return None
    return out.stdout.strip() or None if out.returncode == 0 else None


def _print_figure(key: str, value: Any, indent: str) -> None:
    if isinstance(value, dict) and value and all(isinstance(v, dict) for v in value.values()):
        print(f"{indent}{key}:")
        for k, v in value.items():
            print(f"{indent}  {k}: " + ", ".join(f"{a}={b}" for a, b in v.items()))
        return
    print(f"{indent}{key}: {value}")


def _fmt(v: float, unit: str) -> str:
    if unit == "s":
        return f"{v * 1e3:.3f} ms"
    return f"{v:.4g} {unit}"


def run(args: argparse.Namespace) -> int:
    tool_logging(args, "bench")
    benches = all_benchmarks()
    if args.names:
        benches = {k: v for k, v in benches.items() if any(k == n or k.startswith(n) for n in args.names)}
    if args.exclude:
        benches = {k: v for k, v in benches.items() if not any(k == n or k.startswith(n) for n in args.exclude)}
    if args.list:
        for name in benches:
            print(name)
        return 0
    results: list[dict[str, Any]] = []
    started = dt.datetime.now(dt.UTC).isoformat(timespec="seconds")
    t0 = time.monotonic()
    for name, fn in benches.items():
        log.info("running %s", name)
        one_t0 = time.monotonic()
        try:
            rep = fn()
            row = rep.as_dict()
        except Exception as exc:  # one failing benchmark must not hide the others
            log.error("benchmark %s failed: %s", name, exc)
            row = {"name": name, "error": f"{type(exc).__name__}: {exc}", "trace": traceback.format_exc(limit=3)}
        row["wall_s"] = round(time.monotonic() - one_t0, 3)
        log.info("%s took %.1f s", name, row["wall_s"])
        results.append(row)
    out = {
        "benchmarks": results,
        "wall_s": round(time.monotonic() - t0, 3),
        "cores": os.cpu_count(),
        "machine": platform.machine(),
        "python": platform.python_version(),
        "commit": _commit(),
        "started_utc": started,
    }
    if args.json:
        print(json.dumps(_finite(out)))
        return 0
    w = max([len(r["name"]) for r in results] + [9])
    print(f"{'benchmark':<{w}}  {'median':>12}  {'p95':>12}  {'baseline':>12}  {'ratio':>8}  baseline is")
    for r in results:
        if "error" in r:
            print(f"{r['name']:<{w}}  ERROR {r['error']}")
            continue
        unit = r["unit"]
        m, b = r["measured"], r["baseline"]
        print(
            f"{r['name']:<{w}}  {_fmt(m['median'], unit):>12}  {_fmt(m['p95'], unit):>12}  "
            f"{_fmt(b['median'], unit):>12}  {r['ratio']:>8.3g}  {r['baseline_name']}"
        )
        for k, v in r["figures"].items():
            _print_figure(k, v, " " * (w + 4))
    sys.stdout.flush()
    return 0
