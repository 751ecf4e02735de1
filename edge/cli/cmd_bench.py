"""`pothole bench [--json] [NAME...]`: every registered benchmark, each beside its baseline."""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
import traceback
from typing import Any

from edge.bench import all_benchmarks
from edge.cli.common import tool_logging

log = logging.getLogger("edge.bench")


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("names", nargs="*", help="benchmark names or prefixes (default: all)")
    parser.add_argument("--json", action="store_true", help="one JSON object on stdout")
    parser.add_argument("--list", action="store_true", help="list the registered benchmarks")


def _fmt(v: float, unit: str) -> str:
    if unit == "s":
        return f"{v * 1e3:.3f} ms"
    return f"{v:.4g} {unit}"


def run(args: argparse.Namespace) -> int:
    tool_logging(args, "bench")
    benches = all_benchmarks()
    if args.names:
        benches = {k: v for k, v in benches.items() if any(k == n or k.startswith(n) for n in args.names)}
    if args.list:
        for name in benches:
            print(name)
        return 0
    results: list[dict[str, Any]] = []
    t0 = time.monotonic()
    for name, fn in benches.items():
        log.info("running %s", name)
        started = time.monotonic()
        try:
            rep = fn()
            row = rep.as_dict()
        except Exception as exc:  # one failing benchmark must not hide the others
            log.error("benchmark %s failed: %s", name, exc)
            row = {"name": name, "error": f"{type(exc).__name__}: {exc}", "trace": traceback.format_exc(limit=3)}
        row["wall_s"] = round(time.monotonic() - started, 3)
        results.append(row)
    out = {"benchmarks": results, "wall_s": round(time.monotonic() - t0, 3)}
    if args.json:
        print(json.dumps(out))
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
            f"{_fmt(b['median'], unit):>12}  {r['ratio']:>8.3f}  {r['baseline_name']}"
        )
        for k, v in r["figures"].items():
            print(f"{'':<{w}}    {k}: {v}")
    sys.stdout.flush()
    return 0
