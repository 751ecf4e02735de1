"""`pothole eval --drives N --speeds ...`: render random drives, run the system on each through `sim play`,
match what it found against the truth, aggregate per pipeline.

Each drive is rendered into the work folder under a key of its inputs (seed, speed, pothole count, drive
index, sensors, config file hash) and reused when its drive.json is there. For each drive the drivers and
services that exist in this checkout are started, `sim play` runs the drive, and each pipeline's found
potholes are read. The fusion/mono/tracker services do not exist yet: a pipeline whose service is missing
reports null (the render and play still run and are reported under "drives").
"""

from __future__ import annotations

import argparse
import hashlib
import importlib.util
import json
import logging
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from edge.config import load_config
from tools.sim import matcher, truth
from tools.sim.render import render
from tools.sim.scenario import random_scenario

log = logging.getLogger("tools.eval")
ROOT = Path(__file__).resolve().parents[2]
SIM_VEHICLE = ROOT / "edge" / "data" / "sim-vehicle.toml"
DRIVER_NAMES = {"velodyne": "lidar", "gps": "gnss", "can": "can"}
PIPELINE_SERVICES = {"fusion": ("services.fusion", "services.tracker"), "mono": ("services.mono", "services.tracker")}


def _exists(module: str) -> bool:
    try:
        return importlib.util.find_spec(module) is not None
    except ModuleNotFoundError:
        return False


def _built(pipeline: str) -> bool:
    return all(_exists(m) for m in PIPELINE_SERVICES[pipeline])


def _cmd(*args: str, config: str | None) -> list[str]:
    return [sys.executable, "-m", "edge", *args] + (["--config", config] if config else [])


def run_drive(drive: Path, config: str | None, cfg_names: dict[str, list[str]], rate: float) -> dict[str, Any]:
    """Start the drivers that exist, play the drive, stop them. Returns what ran."""
    procs: list[tuple[str, subprocess.Popen[bytes]]] = []
    logs = drive / "logs"
    logs.mkdir(exist_ok=True)
    for kind, section in DRIVER_NAMES.items():
        if not _exists(f"drivers.{kind}"):
            continue
        for name in cfg_names.get(section, []):
            f = (logs / f"driver-{kind}-{name}.log").open("wb")
            procs.append((f"driver-{kind}-{name}", subprocess.Popen(
                _cmd("driver", kind, "--name", name, config=config), stdout=subprocess.DEVNULL, stderr=f)))  # fmt: skip
    time.sleep(1.0 if procs else 0.0)
    t0 = time.monotonic()
    with (logs / "sim-play.log").open("wb") as f:
        play = subprocess.run(_cmd("sim", "play", str(drive), "--rate", str(rate), config=config),
                              stdout=subprocess.PIPE, stderr=f, timeout=600)  # fmt: skip
    played = time.monotonic() - t0
    for _, p in procs:
        p.terminate()
    for _, p in procs:
        try:
            p.wait(timeout=10)
        except subprocess.TimeoutExpired:
            p.kill()
    out: dict[str, Any] = {"play_rc": play.returncode, "play_s": round(played, 2), "drivers": [n for n, _ in procs]}
    try:
        out["sent"] = json.loads(play.stdout.decode().strip().splitlines()[-1])["sent"]
    except (IndexError, json.JSONDecodeError, KeyError):
        out["sent"] = None
    return out


def evaluate(args: argparse.Namespace, speeds: list[float]) -> dict[str, Any]:
    config = args.config
    cfg = load_config(config or str(SIM_VEHICLE))
    cfg_hash = hashlib.sha256(Path(config or SIM_VEHICLE).read_bytes()).hexdigest()[:12]
    names = {"lidar": list(cfg.lidar), "gnss": list(cfg.gnss), "can": list(cfg.can), "camera": list(cfg.camera)}
    pipelines = ["fusion", "mono"] if args.pipeline == "both" else [args.pipeline]
    built = {p: _built(p) for p in pipelines}
    # the camera is rendered for the pipelines that use it; none exists yet, so it is skipped until one does
    sensors = ("truth", "gnss", "can", "lidar") + (("camera",) if any(built.values()) else ())
    work = Path(args.work) if args.work else Path(tempfile.gettempdir()) / "pothole-eval"
    results: dict[str, list[matcher.MatchResult]] = {p: [] for p in pipelines}
    drives: list[dict[str, Any]] = []
    for speed in speeds:
        for i in range(args.drives):
            seed = args.seed * 1000 + i
            key = f"s{seed}-v{speed:g}-n{args.potholes}-{'+'.join(sensors)}-{cfg_hash}"
            drive = work / key
            t0 = time.monotonic()
            cached = (drive / "drive.json").exists()
            if not cached:
                render(random_scenario(args.potholes, seed, speed), cfg, drive, sensors)
            rendered_s = time.monotonic() - t0
            info = run_drive(drive, config, names, args.rate)
            info.update({"speed_mph": speed, "seed": seed, "folder": str(drive), "cached": cached,
                         "render_s": round(rendered_s, 2)})  # fmt: skip
            drives.append(info)
            tr = truth.read(drive / "truth.json")
            for p in pipelines:
                found_file = drive / f"found-{p}.json"
                if built[p] and found_file.exists():
                    results[p].append(matcher.match(tr, matcher.read_found(found_file)))
            log.info("drive %s: rendered in %.1f s (cached: %s), played in %.1f s", key, rendered_s, cached,
                     info["play_s"])  # fmt: skip
    return {
        "speeds_mph": speeds,
        "drives_per_speed": args.drives,
        "rendered": list(sensors),
        "pipelines": {p: (matcher.summarise(results[p]) if built[p] and results[p] else None) for p in pipelines},
        "drives": drives,
    }
