"""Benchmarks of the virtual vehicle: simulated seconds rendered per wall second, per sensor.

Each measures the wall time of rendering one sensor period (a LiDAR rotation, a camera frame, the whole
drive's NMEA or CAN) against the baseline of that period itself (real time): a ratio below 1 renders faster
than real time; figures["sim_s_per_wall_s"] is the inverse.
"""

from __future__ import annotations

from functools import cache
from pathlib import Path

from edge.config import load_config
from edge.config.schema import Config
from tools.bench.registry import BenchReport, constant, measure, register, stats
from tools.sim import can as sim_can
from tools.sim import gnss
from tools.sim.camera import CameraSim
from tools.sim.geo import Anchor
from tools.sim.lidar import LidarSim
from tools.sim.scenario import Scenario, load
from tools.sim.surface import Surface
from tools.sim.vehicle import Trajectory

ROOT = Path(__file__).resolve().parents[2]


@cache
def _world() -> tuple[Scenario, Config, Surface, Trajectory]:
    sc = load(ROOT / "tools" / "sim" / "scenarios" / "default.toml")
    cfg = load_config(str(ROOT / "edge" / "data" / "sim-vehicle.toml"))
    surf = Surface(sc)
    return sc, cfg, surf, Trajectory(surf, sc.vehicle, sc.seed)


def _report(name: str, what: str, period_s: float, fn: object, repeat: int) -> BenchReport:
    st = measure(fn, repeat=repeat, warmup=1)  # type: ignore[arg-type]
    return BenchReport(
        name=name,
        what=what,
        measured=st,
        baseline_name=f"real time ({period_s:g} s simulated)",
        baseline=constant(period_s),
        figures={"sim_s_per_wall_s": period_s / st.median},
    )


@register("sim.lidar_sweep")
def bench_lidar() -> BenchReport:
    sc, cfg, surf, traj = _world()
    sim = LidarSim(surf, traj, cfg.lidar["roof"], sc.seed)
    first = 1800 * 60  # 6 s in: potholes in view
    n = 1800  # one 10 Hz rotation of a VLP-32C
    return _report(
        "sim.lidar_sweep",
        "ray-cast one VLP-32C rotation (57.6k rays) with noise, default scenario",
        n * sim.model.sequence_us * 1e-6,
        lambda: sim.firings(first, n),
        5,
    )


@register("sim.camera_frame")
def bench_camera() -> BenchReport:
    sc, cfg, surf, traj = _world()
    cam = CameraSim(surf, traj, cfg.camera["front"], sc.seed)
    k = [130]

    def one() -> None:
        cam.render(k[0])
        k[0] += 1

    return _report(
        "sim.camera_frame", "render one 1280x720 frame, default scenario", 1 / cfg.camera["front"].fps, one, 5
    )


@register("sim.camera_drive")
def bench_camera_drive() -> BenchReport:
    """Frames spread over the whole default drive (potholes near and far, the speed hump filling the view,
    the rut): the mean is what a full render costs per frame."""
    import time

    sc, cfg, surf, traj = _world()
    cam = CameraSim(surf, traj, cfg.camera["front"], sc.seed)
    frames = list(range(5, cam.n_frames(), 23))
    cam.render(frames[0])
    samples = []
    for k in frames:
        t0 = time.perf_counter()
        cam.render(k)
        samples.append(time.perf_counter() - t0)
    st = stats(samples)
    period = 1 / cfg.camera["front"].fps
    mean = float(sum(samples) / len(samples))
    return BenchReport(
        name="sim.camera_drive",
        what=f"render every 23rd frame of the default drive ({len(frames)})",
        measured=st,
        baseline_name=f"real time ({period:g} s simulated)",
        baseline=constant(period),
        figures={"mean_s": mean, "sim_s_per_wall_s": period / mean, "drive_camera_s": mean * cam.n_frames()},
    )


@register("sim.gnss_drive")
def bench_gnss() -> BenchReport:
    sc, cfg, _surf, traj = _world()
    a = Anchor(sc.origin_lat_deg, sc.origin_lon_deg)
    return _report(
        "sim.gnss_drive",
        "NMEA RMC/GGA/VTG/GST of the whole default drive",
        traj.duration_s,
        lambda: gnss.render(traj, a, cfg.gnss["main"].antenna.xyz_m, sc.start, sc.seed),
        3,
    )


@register("sim.can_drive")
def bench_can() -> BenchReport:
    _sc, cfg, _surf, traj = _world()
    c = cfg.can["vehicle"]
    return _report(
        "sim.can_drive",
        "Toyota SPEED/WHEEL_SPEEDS/KINEMATICS candump of the whole default drive",
        traj.duration_s,
        lambda: sim_can.candump(sim_can.frames(traj, c.protocol, c.dbc), 0.0),
        3,
    )
