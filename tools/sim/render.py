"""Writing a drive folder: truth.json, gps.nmea, can.log, lidar.pcap, camera.avi + camera.stamps.csv, drive.json.

Deterministic: the same scenario, seed and vehicle config give byte-identical files. Every device time is
the scenario's start_utc plus the drive time; `sim play` rebases them to the wall clock. drive.json says what
was rendered (the manifest `sim play` reads). With two or more CPUs the camera renders in a second process
(spawned: it rebuilds the surface and trajectory from the scenario) while this one renders the rest; each
sensor's output depends only on its inputs, so the files are the same either way.
"""

from __future__ import annotations

import json
import logging
import multiprocessing
import os
import shutil
import time
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import asdict
from pathlib import Path
from typing import Any

from edge.config.schema import CameraConfig, Config
from tools.sim import can as sim_can
from tools.sim import gnss, truth
from tools.sim.geo import Anchor
from tools.sim.lidar import LidarSim
from tools.sim.pcap import PcapWriter
from tools.sim.scenario import Scenario
from tools.sim.surface import Surface
from tools.sim.vehicle import Trajectory

log = logging.getLogger("tools.sim.render")

SENSORS = ("truth", "gnss", "can", "lidar", "camera")


def _camera(
    sc: Scenario,
    cam_cfg: CameraConfig,
    path: Path,
    limit: int | None,
    surface: Surface | None = None,
    traj: Trajectory | None = None,
) -> tuple[int, float]:
    """Render the camera video (in the worker process: rebuilding the surface and trajectory). (frames, seconds)."""
    import cv2

    from tools.sim.camera import render_video

    t0 = time.perf_counter()
    if surface is None or traj is None:
        cv2.setNumThreads(1)  # the other core renders the LiDAR
        surface = Surface(sc)
        traj = Trajectory(surface, sc.vehicle, sc.seed)
    frames = render_video(surface, traj, cam_cfg, path, sc.seed, limit)
    return frames, time.perf_counter() - t0


def render(
    sc: Scenario,
    cfg: Config,
    out: Path,
    sensors: tuple[str, ...] = SENSORS,
    camera_frames: int | None = None,
    parallel: bool | None = None,
) -> dict[str, Any]:
    """Render the drive into out (emptied first). Returns the manifest (also in drive.json).

    parallel: the camera in a second process (default: when there are two or more CPUs)."""
    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)
    cam_cfg = next(iter(cfg.camera.values()), None)
    want_camera = "camera" in sensors and cam_cfg is not None
    if parallel is None:
        parallel = len(os.sched_getaffinity(0)) >= 2
    pool: ProcessPoolExecutor | None = None
    cam_job: Future[tuple[int, float]] | None = None
    if want_camera and parallel:
        assert cam_cfg is not None
        pool = ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn"))
        cam_job = pool.submit(_camera, sc, cam_cfg, out / "camera.avi", camera_frames)
    try:
        return _render(sc, cfg, out, sensors, camera_frames, cam_job)
    finally:
        if pool is not None:
            pool.shutdown(wait=True, cancel_futures=True)


def _render(
    sc: Scenario,
    cfg: Config,
    out: Path,
    sensors: tuple[str, ...],
    camera_frames: int | None,
    cam_job: Future[tuple[int, float]] | None,
) -> dict[str, Any]:
    surface = Surface(sc)
    traj = Trajectory(surface, sc.vehicle, sc.seed)
    anchor = Anchor(sc.origin_lat_deg, sc.origin_lon_deg)
    start = sc.start
    start_s = sc.start_ns / 1e9
    timings: dict[str, float] = {}
    manifest: dict[str, Any] = {
        "version": 1,
        "scenario": asdict(sc),
        "start_utc": sc.start_utc,
        "start_ns": sc.start_ns,
        "duration_s": round(traj.duration_s, 6),
        "files": {},
    }
    t0 = time.perf_counter()
    if "truth" in sensors:
        truth.write(truth.build(surface), out / "truth.json")
        manifest["files"]["truth"] = "truth.json"
    timings["truth"] = time.perf_counter() - t0
    gnss_cfg = next(iter(cfg.gnss.values()), None)
    antenna = gnss_cfg.antenna.xyz_m if gnss_cfg else (1.0, 0.0, 1.8)
    t0 = time.perf_counter()
    text, track = gnss.render(traj, anchor, antenna, start, sc.seed)
    if "gnss" in sensors:
        (out / "gps.nmea").write_bytes(text.encode("ascii"))
        manifest["files"]["gnss"] = "gps.nmea"
    timings["gnss"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    can_cfg = next(iter(cfg.can.values()), None)
    if "can" in sensors and can_cfg is not None:
        fr = sim_can.frames(traj, can_cfg.protocol, can_cfg.dbc, can_cfg.j1939_source_address)
        (out / "can.log").write_text(sim_can.candump(fr, start_s), encoding="ascii")
        manifest["files"]["can"] = "can.log"
        manifest["can_protocol"] = can_cfg.protocol
    timings["can"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    lidar_cfg = next(iter(cfg.lidar.values()), None)
    if "lidar" in sensors and lidar_cfg is not None:
        us_past_hour = round((start_s % 3600.0) * 1e6)
        sim = LidarSim(surface, traj, lidar_cfg, sc.seed, start_us_past_hour=us_past_hour)
        w = PcapWriter(out / "lidar.pcap")
        n = 0
        for p in sim.packets(start_s, (track[:, 0], track[:, 1], track[:, 2])):
            port = 2368 if p.port_kind == "data" else 8308
            w.write(start_s + p.t_s, p.payload, port)
            n += 1
        w.close()
        manifest["files"]["lidar"] = "lidar.pcap"
        manifest["lidar_model"] = lidar_cfg.model
        manifest["lidar_packets"] = n
    timings["lidar"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    cam_cfg = next(iter(cfg.camera.values()), None)
    if "camera" in sensors and cam_cfg is not None:
        if cam_job is not None:
            frames, timings["camera"] = cam_job.result()
            timings["camera_wait"] = time.perf_counter() - t0
        else:
            frames, timings["camera"] = _camera(sc, cam_cfg, out / "camera.avi", camera_frames, surface, traj)
        manifest["files"]["camera"] = "camera.avi"
        manifest["files"]["camera_stamps"] = "camera.stamps.csv"
        manifest["camera_frames"] = frames
    else:
        timings["camera"] = 0.0
    (out / "drive.json").write_text(json.dumps(manifest, indent=1, sort_keys=True, default=str) + "\n")
    for k, v in timings.items():
        log.info("rendered %s in %.2f s (drive %.1f s)", k, v, traj.duration_s)
    manifest["timings_s"] = timings
    return manifest
