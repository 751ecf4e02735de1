"""`pothole demo`: the main job on the built-in simulated vehicle, end to end.

Renders the default drive (cached by its inputs), starts every driver and service as its own process,
plays the drive through the real interfaces, waits for it to end, and prints the potholes found beside the
truth. Writes DIR/queue.sqlite, DIR/truth.json and DIR/report.json, and says how to sync. `--cpus N` confines
every vehicle process to N CPUs (tools/sim/cpu_limit.py); when the computer was too slow to keep up and LiDAR
sweeps were lost, a warning line on stderr says so (tools/sim/realtime.py), so a slow machine is not mistaken
for a bad pipeline.
"""

from __future__ import annotations

import argparse
import json
import logging
import shutil
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

from edge.cli.common import CliError, config_from, fail, tool_logging

log = logging.getLogger("tools.demo")

DEFAULT_SCENARIO = Path(__file__).resolve().parent / "sim" / "scenarios" / "default.toml"
SENSORS = ("truth", "gnss", "can", "lidar", "camera")


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scenario", default=str(DEFAULT_SCENARIO), help="scenario TOML (default: the 300 m road)")
    parser.add_argument("--speed-mph", type=float, default=None, help="drive at this constant speed instead")
    parser.add_argument(
        "--pipeline",
        choices=["fusion", "mono", "both"],
        default="both",
        help="whose potholes the table shows (both: the tracker's records)",
    )
    parser.add_argument("--out", default="demo-out", help="output folder")
    parser.add_argument("--rate", type=float, default=1.0, help="play faster (>1) or slower than real time")
    parser.add_argument(
        "--cpus",
        type=int,
        default=None,
        metavar="N",
        help="confine every vehicle process (drivers, services, tracker) to N CPUs; sim play runs on the others",
    )


def _fmt(v: float | None, scale: float = 1.0, digits: int = 0) -> str:
    return "-" if v is None else f"{v * scale:.{digits}f}"


def table(truth: dict[str, Any], result: Any) -> str:
    pairs = {p.truth_id: p for p in result.pairs}
    head = (
        f"{'id':<6} {'size':<7} {'depth mm':>9} {'found':>7} {'area m2':>8} {'area err':>9} "
        f"{'vol err':>8} {'FHWA':<9} {'agrees':<6} {'pos err m':>9}"
    )
    lines = [head, "-" * len(head)]
    for tp in truth["potholes"]:
        p = pairs.get(tp["id"])
        found_depth = None if p is None or p.depth_err_m is None else tp["depth_max_m"] + p.depth_err_m
        lines.append(
            f"{tp['id']:<6} {tp['size_class']:<7} {_fmt(tp['depth_max_m'], 1000):>9} "
            f"{('missed' if p is None else _fmt(found_depth, 1000)):>7} {_fmt(tp['area_m2'], 1, 3):>8} "
            f"{_fmt(None if p is None else p.area_err_pct, 1, 1) + ' %':>9} "
            f"{_fmt(None if p is None else p.volume_err_pct, 1, 1) + ' %':>8} {tp['severity_fhwa']!s:<9} "
            f"{('-' if p is None or p.severity_agrees is None else ('yes' if p.severity_agrees else 'no')):<6} "
            f"{_fmt(None if p is None else p.position_err_m, 1, 2):>9}"
        )
    kinds = ", ".join(f"{k} {v}" for k, v in result.false_positives_by_kind.items())
    lines.append(
        f"found {result.found}, matched {len(result.pairs)} of {result.truth}, duplicates {result.duplicates}, "
        f"false positives {result.false_positives}" + (f" ({kinds})" if kinds else "")
    )
    return "\n".join(lines) + "\n"


def run(args: argparse.Namespace) -> int:
    tool_logging(args, "demo")
    try:
        cfg = config_from(args)
    except CliError as exc:
        return fail(str(exc))
    from tools.sim import matcher, scenario, truth
    from tools.sim.cpu_limit import CpuLimitError, available_cpus, vehicle_cpus
    from tools.sim.drive_cache import rendered_drive
    from tools.sim.realtime import summarise, too_slow_warning
    from tools.sim.system_run import run_system

    try:
        cpus = vehicle_cpus(args.cpus)
    except CpuLimitError as exc:
        return fail(str(exc))
    try:
        sc = scenario.load(args.scenario)
    except (OSError, ValueError) as exc:
        return fail(f"scenario {args.scenario}: {exc}")
    if args.speed_mph is not None:
        sc = replace(sc, vehicle=replace(sc.vehicle, speed_mph=args.speed_mph, segments=()))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.monotonic()
    drive, cached = rendered_drive(sc, cfg, SENSORS)
    render_s = time.monotonic() - t0
    log.info("drive %s (%s in %.1f s)", drive, "cached" if cached else "rendered", render_s)
    t0 = time.monotonic()
    result = run_system(drive, out / "run", args.config, rate=args.rate, cpus=cpus)
    run_s = time.monotonic() - t0
    realtime = summarise(
        [result.info.get("realtime") or {}],
        cpus=len(cpus) if cpus is not None else len(available_cpus()),
        confined=cpus is not None,
        hog=False,
    )
    tr = truth.read(drive / "truth.json")
    shutil.copy(drive / "truth.json", out / "truth.json")
    if result.queue.exists():
        shutil.copy(result.queue, out / "queue.sqlite")
    report: dict[str, Any] = {
        "drive": str(drive),
        "scenario": sc.name,
        "speed_mph": sc.vehicle.speed_mph,
        "render_s": round(render_s, 1),
        "cached": cached,
        "run_s": round(run_s, 1),
        "run": result.info,
        "realtime_summary": realtime,
        "pipelines": {},
    }
    shown = None
    for name, found in result.found.items():
        if found is None:
            report["pipelines"][name] = None
            continue
        res = matcher.match(tr, found)
        report["pipelines"][name] = matcher.summarise([res])
        if name == args.pipeline:
            shown = res
    (out / "report.json").write_text(json.dumps(report, indent=2))
    out_stream = sys.stdout
    out_stream.write(
        f"Pothole Edge demo: {sc.name}, {len(tr['potholes'])} potholes, "
        f"{sc.vehicle.speed_mph or 0:g} mph; pipeline {args.pipeline}\n\n"
    )
    if shown is None:
        out_stream.write(f"no results for pipeline {args.pipeline} (its service is not built or did not run)\n")
    else:
        out_stream.write(table(tr, shown))
    out_stream.write(
        "\nper pipeline: "
        + ", ".join(
            f"{k}: " + ("not run" if v is None else f"recall {v['recall']:.2f} precision {v['precision'] or 0:.2f}")
            for k, v in report["pipelines"].items()
        )
        + "\n"
    )
    warning = too_slow_warning(realtime)
    if warning is not None:
        out_stream.flush()  # the warning comes after the table it qualifies
        log.warning("%s", warning)
    out_stream.write(f"\nwrote {out / 'queue.sqlite'}, {out / 'truth.json'}, {out / 'report.json'}\n")
    out_stream.write(f"sync it: pothole sync --queue {out / 'queue.sqlite'} --to file:{out / 'potholes.gpkg'}\n")
    return 0
