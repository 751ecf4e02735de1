"""Rendered frames of a simulated drive for the mono tests (cached under /tmp: rendering is slow)."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np

from edge.config import load_config, shipped_config_path
from tools.sim.camera import CameraSim
from tools.sim.scenario import MPH, PotholeSpec, RoadSpec, Scenario, VehicleSpec
from tools.sim.surface import Surface
from tools.sim.vehicle import Trajectory

CACHE = Path("/tmp/pothole-mono-test-frames")
POTHOLE_S = 40.0
DEPTH_M = 0.05


def drive(mph: float = 30.0) -> tuple[Surface, Trajectory, CameraSim]:
    cam = load_config(shipped_config_path()).camera["front"]
    pots = (PotholeSpec(s_m=POTHOLE_S, t_m=-2.6, length_m=0.6, width_m=0.45, depth_m=DEPTH_M, id="a"),)
    sc = Scenario(seed=3, road=RoadSpec(length_m=120), vehicle=VehicleSpec(speed_mph=mph), potholes=pots)
    surf = Surface(sc)
    traj = Trajectory(surf, sc.vehicle, sc.seed)
    return surf, traj, CameraSim(surf, traj, cam, 3)


def frame_at(mph: float, k: int, sim: CameraSim) -> np.ndarray:
    CACHE.mkdir(exist_ok=True)
    fn = CACHE / f"{mph:g}-{k:05d}.png"
    img = cv2.imread(str(fn)) if fn.exists() else None
    if img is None:
        img = sim.render(k)
        cv2.imwrite(str(fn), img)
    return img


def frame_index(mph: float, distance_m: float, fps: float = 30.0) -> int:
    return round((POTHOLE_S - distance_m) / (mph * MPH) * fps)


def to_vehicle(traj: Trajectory, t: float, x: float, y: float) -> tuple[float, float]:
    pose = traj.pose(t)
    c, s = math.cos(pose.yaw[0]), math.sin(pose.yaw[0])
    dx, dy = x - pose.x[0], y - pose.y[0]
    return c * dx + s * dy, -s * dx + c * dy
