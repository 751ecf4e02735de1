"""Rendered drives cached by their inputs: the scenario, the vehicle config, the sensors, the simulator code."""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import asdict
from pathlib import Path

from edge.config import Config, to_toml
from tools.sim.render import render
from tools.sim.scenario import Scenario

_SIM_DIR = Path(__file__).resolve().parent
# the modules whose code decides the rendered bytes (not the player, the matcher, the evaluation...)
RENDER_MODULES = (
    "scenario",
    "geo",
    "road",
    "potholes",
    "distractors",
    "surface",
    "vehicle",
    "raycast",
    "lidar",
    "pcap",
    "camera",
    "gnss",
    "can",
    "truth",
    "render",
)


def cache_root() -> Path:
    base = os.environ.get("POTHOLE_CACHE") or os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "pothole-edge" / "drives"


def _code_hash() -> str:
    h = hashlib.sha256()
    for name in RENDER_MODULES:
        path = _SIM_DIR / f"{name}.py"
        h.update(path.name.encode())
        h.update(path.read_bytes())
    for dep in ("drivers/velodyne_encode.py", "drivers/velodyne_models.py", "drivers/camera_stamps.py"):
        p = _SIM_DIR.parents[1] / dep
        if p.exists():
            h.update(p.read_bytes())
    return h.hexdigest()[:12]


def drive_key(sc: Scenario, cfg: Config, sensors: tuple[str, ...]) -> str:
    blob = json.dumps({"scenario": asdict(sc), "sensors": sensors}, sort_keys=True) + to_toml(cfg)
    return f"{sc.name}-{hashlib.sha256(blob.encode()).hexdigest()[:12]}-{_code_hash()}"


def rendered_drive(sc: Scenario, cfg: Config, sensors: tuple[str, ...], root: Path | None = None) -> tuple[Path, bool]:
    """The drive folder for these inputs, rendering it first when it is not cached. (folder, was cached)."""
    folder = (root or cache_root()) / drive_key(sc, cfg, sensors)
    if (folder / "drive.json").exists():
        return folder, True
    tmp = folder.with_name(folder.name + ".partial")
    render(sc, cfg, tmp, sensors)
    if folder.exists():
        import shutil

        shutil.rmtree(folder)
    tmp.rename(folder)
    return folder, False
