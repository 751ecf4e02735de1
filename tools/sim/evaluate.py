"""`pothole eval --drives N --speeds ...`: render random drives, run the whole system on each through
`sim play`, match what each pipeline found against the truth, aggregate per pipeline.

Drives are rendered once and cached by their inputs (tools/sim/drive_cache.py). One play per drive yields
all three pipelines (tools/sim/system_run.py): `fusion` and `mono` (each pipeline's observations through the
tracker engine alone) and `both` (the real tracker's queue). A pipeline whose service is not in this checkout,
or is disabled in the config, reports null.
"""

from __future__ import annotations

import argparse
import logging
import time
from pathlib import Path
from typing import Any

from edge.config import load_config
from tools.sim import matcher, truth
from tools.sim.drive_cache import cache_root, rendered_drive
from tools.sim.scenario import random_scenario
from tools.sim.system_run import module_exists, run_system

log = logging.getLogger("tools.eval")

ALL_PIPELINES = ("fusion", "mono", "both")


def sensors_for(pipelines: list[str]) -> tuple[str, ...]:
    """The camera is rendered only when a camera pipeline will run (it is the costly sensor)."""
    camera = "mono" in pipelines or "both" in pipelines or module_exists("services.detector")
    return ("truth", "gnss", "can", "lidar") + (("camera",) if camera and module_exists("services.mono") else ())


def evaluate(args: argparse.Namespace, speeds: list[float]) -> dict[str, Any]:
    cfg = load_config(args.config)
    pipelines = list(ALL_PIPELINES) if args.pipeline in (None, "all") else [args.pipeline]
    sensors = sensors_for(pipelines)
    work = Path(args.work) if args.work else cache_root().parent / "eval"
    results: dict[str, list[matcher.MatchResult]] = {p: [] for p in pipelines}
    ran: dict[str, bool] = dict.fromkeys(pipelines, False)
    drives: list[dict[str, Any]] = []
    by_speed: dict[str, dict[str, list[matcher.MatchResult]]] = {}
    for speed in speeds:
        for i in range(args.drives):
            seed = args.seed * 1000 + i
            t0 = time.monotonic()
            sc = random_scenario(args.potholes, seed, speed)
            drive, cached = rendered_drive(sc, cfg, sensors, root=work / "drives")
            render_s = time.monotonic() - t0
            run = run_system(drive, work / "runs" / drive.name, args.config, rate=args.rate)
            tr = truth.read(drive / "truth.json")
            entry: dict[str, Any] = {"speed_mph": speed, "seed": seed, "folder": str(drive), "cached": cached,
                                     "render_s": round(render_s, 2), **run.info}  # fmt: skip
            for p in pipelines:
                found = run.found.get(p)
                if found is None:
                    continue
                ran[p] = True
                res = matcher.match(tr, found)
                results[p].append(res)
                by_speed.setdefault(f"{speed:g}", {}).setdefault(p, []).append(res)
                entry[f"{p}_found"] = len(found)
            drives.append(entry)
            log.info("drive %s at %g mph: render %.1f s (cached %s), play %.1f s", drive.name, speed, render_s,
                     cached, run.info.get("play_s", 0.0))  # fmt: skip
    return {
        "speeds_mph": speeds,
        "drives_per_speed": args.drives,
        "rendered": list(sensors),
        "pipelines": {p: (matcher.summarise(results[p]) if ran[p] else None) for p in pipelines},
        "by_speed": {s: {p: matcher.summarise(r) for p, r in d.items()} for s, d in by_speed.items()},
        "drives": drives,
    }
