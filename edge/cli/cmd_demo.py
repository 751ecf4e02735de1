"""`pothole demo`: the main job on the built-in simulated vehicle.

Until the virtual vehicle (tools/sim) exists, the demo starts the drivers that are built, as separate
processes, shows their live health and message rates, and says what is missing.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import logging
import sys
import time
from collections.abc import Mapping
from pathlib import Path

from edge.bus import Bus
from edge.cli.cmd_health import format_table, gather
from edge.cli.common import CliError, config_from, fail, tool_logging
from edge.config import process_names
from edge.launcher import Launcher

log = logging.getLogger("edge.demo")

_PARTS = {
    "drivers.velodyne": "Velodyne driver",
    "drivers.camera": "camera driver",
    "drivers.gps": "GPS driver",
    "drivers.can": "CAN driver",
    "tools.sim": "virtual vehicle (sim render/play)",
    "services.fusion": "fusion service",
    "services.mono": "mono service",
    "services.tracker": "tracker and queue",
}


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", default="demo-out", help="output folder (logs, report.json)")
    parser.add_argument("--seconds", type=float, default=4.0, help="how long to watch the processes")


def _available(module: str) -> bool:
    try:
        return importlib.util.find_spec(module) is not None
    except ModuleNotFoundError:
        return False


def run(args: argparse.Namespace) -> int:
    tool_logging(args, "demo")
    try:
        cfg = config_from(args)
    except CliError as exc:
        return fail(str(exc))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if cfg.sim is not None:
        Path(cfg.sim.run_dir).mkdir(parents=True, exist_ok=True)
    built = {m: _available(m) for m in _PARTS}
    drivers: list[tuple[str, Mapping[str, object], str]] = [
        ("velodyne", cfg.lidar, "drivers.velodyne"),
        ("camera", cfg.camera, "drivers.camera"),
        ("gps", cfg.gnss, "drivers.gps"),
        ("can", cfg.can, "drivers.can"),
    ]
    with Launcher(out / "logs", args.config) as launcher, Bus(cfg, None) as bus:
        for kind, sensors, module in drivers:
            if built[module]:
                for name in sensors:
                    launcher.start(f"driver-{kind}-{name}", "driver", kind, "--name", name)
        time.sleep(max(0.0, args.seconds - 1.5))
        rows = gather(bus, process_names(cfg), 1.5)
    sys.stdout.write(format_table(rows))
    missing = [label for m, label in _PARTS.items() if not built[m]]
    if missing:
        sys.stdout.write("\nnot built yet: " + ", ".join(missing) + "\n")
        sys.stdout.write("the potholes-against-truth table needs the virtual vehicle and the services\n")
    report = {"vehicle": cfg.vehicle.id, "health": rows, "missing": missing}
    (out / "report.json").write_text(json.dumps(report, indent=2))
    log.info("report written to %s", out / "report.json")
    return 0
