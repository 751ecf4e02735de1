"""The simulated camera (rendering, video, sidecar) and `sim play` into real interfaces."""

from __future__ import annotations

import json
import math
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pynmea2
import pytest
import serial
from harness import make_config

from drivers.camera_stamps import read_sidecar
from edge.config import load_config
from tools.sim.camera import CameraSim
from tools.sim.render import render
from tools.sim.scenario import Scenario, from_dict
from tools.sim.surface import Surface
from tools.sim.vehicle import Trajectory

ROOT = Path(__file__).resolve().parent.parent


def scene() -> Scenario:
    return from_dict(
        {
            "scenario": {"name": "cam", "seed": 5},
            "road": {"length_m": 20.0},
            "vehicle": {"speed_mph": 25.0},
            "potholes": [
                {"s_m": 8.0, "t_m": -1.8, "length_m": 1.0, "width_m": 0.8, "depth_m": 0.06, "id": "a"},
                {
                    "s_m": 9.5,
                    "t_m": -2.8,
                    "length_m": 0.5,
                    "width_m": 0.4,
                    "depth_m": 0.04,
                    "id": "b",
                    "water_fill": 0.5,
                },
            ],
        }
    )


def test_pixels_inside_a_pothole_map_back_inside_its_outline() -> None:
    cfg = load_config(str(ROOT / "edge" / "data" / "sim-vehicle.toml"))
    surf = Surface(scene())
    traj = Trajectory(surf, scene().vehicle, 5)
    cam = CameraSim(surf, traj, cfg.camera["front"], 5)
    img = cam.render(0).astype(np.float64)
    px, py, pz, pix = cam.world_points(0)
    pot = surf.potholes[0]
    inside = pot.rho(px, py) < 0.8
    assert inside.sum() > 500  # 1 m pothole 6.4 m ahead of the camera
    # the rendered world points sit on the surface (the pothole floor included) within 25 m (beyond, the
    # fixed-point steps at grazing incidence leave centimetres, which the image cannot resolve there)
    close = np.hypot(px - px[inside].mean(), py - py[inside].mean()) < 15
    assert np.abs(pz - surf.height(px, py, roughness=False))[close].max() < 0.005
    # projecting those world points through the camera lands on their own pixels
    pose = traj.pose(0.0)
    rb = pose.rotation()[0]
    ex = cfg.camera["front"].extrinsic
    from tools.sim.vehicle import rpy_matrix

    r_cam = rb @ rpy_matrix(*(math.radians(a) for a in ex.rpy_deg))
    o = np.array([pose.x[0], pose.y[0], pose.z[0]]) + rb @ np.asarray(ex.xyz_m)
    pc = (np.stack([px, py, pz], axis=1)[inside] - o) @ r_cam  # camera body frame
    k = cfg.camera["front"].intrinsics
    u = k.cx - k.fx * pc[:, 1] / pc[:, 0]
    v = k.cy - k.fy * pc[:, 2] / pc[:, 0]
    w = cfg.camera["front"].width
    assert np.abs(u - pix[inside] % w).max() < 0.01 and np.abs(v - pix[inside] // w).max() < 0.01
    # pothole interiors are darker than the road around them; the water is darker still
    gray = img.mean(axis=2).ravel()
    ring = (pot.rho(px, py) > 1.3) & (pot.rho(px, py) < 2.0)
    assert gray[pix[inside]].mean() < 0.8 * gray[pix[ring]].mean()
    water = surf.potholes[1].water(px, py)
    assert water.sum() > 20 and gray[pix[water]].mean() < 60


def test_texture_is_fixed_in_the_world() -> None:
    cfg = load_config(str(ROOT / "edge" / "data" / "sim-vehicle.toml"))
    cam_cfg = cfg.camera["front"]
    surf = Surface(scene())
    traj = Trajectory(surf, scene().vehicle, 5)
    cam = CameraSim(surf, traj, cam_cfg, 5)
    a = cam.render(0).astype(np.float32).mean(axis=2)
    b = cam.render(2).astype(np.float32).mean(axis=2)
    px, py, pz, pix = cam.world_points(0)
    rows = pix // cam_cfg.width
    sel = (rows > 500) & (rows < 650) & (surf.potholes[0].rho(px, py) > 1.5)
    # where frame 2 sees the world points of frame 0
    from tools.sim.vehicle import rpy_matrix

    pose = traj.pose(cam.frame_time(2))
    rb = pose.rotation()[0]
    ex = cam_cfg.extrinsic
    r_cam = rb @ rpy_matrix(*(math.radians(x) for x in ex.rpy_deg))
    o = np.array([pose.x[0], pose.y[0], pose.z[0]]) + rb @ np.asarray(ex.xyz_m)
    pc = (np.stack([px, py, pz], axis=1)[sel] - o) @ r_cam
    k = cam_cfg.intrinsics
    u = (k.cx - k.fx * pc[:, 1] / pc[:, 0]).astype(np.float32)
    v = (k.cy - k.fy * pc[:, 2] / pc[:, 0]).astype(np.float32)
    inb = (u > 0) & (u < cam_cfg.width - 1) & (v > 0) & (v < cam_cfg.height - 1)
    u, v, sel = u[inb], v[inb], np.flatnonzero(sel)[inb]
    moved = b[np.rint(v).astype(int), np.rint(u).astype(int)]
    va = a.ravel()[pix[sel]]
    same_place = b.ravel()[pix[sel]]
    c_moved = np.corrcoef(va, moved)[0, 1]
    c_same = np.corrcoef(va, same_place)[0, 1]
    print(c_moved, c_same)
    assert c_moved > 0.7 and c_moved > c_same + 0.1  # the same asphalt grains, moved with the world
    assert np.median(v - pix[sel] // cam_cfg.width) > 5  # the road flows down the image


def test_video_reads_back_with_opencv_and_the_sidecar(tmp_path: Path) -> None:
    cfg = load_config(str(ROOT / "edge" / "data" / "sim-vehicle.toml"))
    render(scene(), cfg, tmp_path / "d", ("truth", "camera"), camera_frames=12)
    cap = cv2.VideoCapture(str(tmp_path / "d" / "camera.avi"))
    frames = []
    while True:
        ok, img = cap.read()
        if not ok:
            break
        frames.append(img)
    assert len(frames) == 12 and frames[0].shape == (720, 1280, 3)
    sc = read_sidecar(tmp_path / "d" / "camera.stamps.csv")
    assert len(sc) == 12 and sc.time == "relative"
    assert np.diff(sc.stamps_ns).tolist() == pytest.approx([1e9 / 30] * 11, abs=1)


def test_sim_play_emits_udp_nmea_and_slcan(tmp_path: Path) -> None:
    cfgpath = make_config(tmp_path)
    cfg = load_config(cfgpath)
    drive = tmp_path / "drive"
    subprocess.run(
        [
            sys.executable,
            "-m",
            "edge",
            "sim",
            "render",
            "--random",
            "2",
            "--length-m",
            "40",
            "--speed-mph",
            "30",
            "--seed",
            "2",
            "--out",
            str(drive),
            "--sensors",
            "truth,gnss,can,lidar",
            "--config",
            str(cfgpath),
        ],
        check=True,
        cwd=ROOT,
        timeout=120,
        capture_output=True,
    )
    lidar = cfg.lidar["roof"]
    data = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    data.bind(("127.0.0.1", lidar.data_port))
    data.settimeout(5.0)
    ready = tmp_path / "ready"
    t_start = time.time()
    play = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "edge",
            "sim",
            "play",
            str(drive),
            "--config",
            str(cfgpath),
            "--ready-file",
            str(ready),
            "--rate",
            "0.5",
            "--device-wait",
            "0",
        ],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    try:
        deadline = time.time() + 20
        while not ready.exists() and time.time() < deadline:
            time.sleep(0.05)
        assert ready.exists()
        gps = serial.serial_for_url(cfg.gnss["main"].port, timeout=3)
        lines = [gps.readline().decode("ascii").strip() for _ in range(8)]
        rmc = [pynmea2.parse(x, check=True) for x in lines if x.startswith("$GPRMC")]
        assert rmc, lines
        # NMEA UTC rebased to the wall clock at play start
        utc = rmc[0].datetime.replace(tzinfo=__import__("datetime").UTC).timestamp()
        assert abs(utc - t_start) < 5
        pkt, _ = data.recvfrom(2048)
        assert len(pkt) == 1206
        stamp_us = int.from_bytes(pkt[1200:1204], "little")
        assert abs(stamp_us / 1e6 - (t_start % 3600)) < 5 or abs(stamp_us / 1e6 - (t_start % 3600)) > 3595
        import can

        bus = can.Bus(interface="slcan", channel=cfg.can["vehicle"].channel, bitrate=500000, sleep_after_open=0)
        msg = bus.recv(timeout=5)
        bus.shutdown()
        assert msg is not None and msg.arbitration_id in (0xB4, 0xAA, 0x24)
        gps.close()
        out, _ = play.communicate(timeout=30)
        assert play.returncode == 0
        sent = json.loads(out.decode().strip().splitlines()[-1])["sent"]
        assert sent["udp"] > 100 and sent["nmea"] > 10 and sent["can"] > 50
    finally:
        if play.poll() is None:
            play.terminate()
            play.wait(timeout=10)
        data.close()
        assert not os.path.exists(cfg.gnss["main"].port)


CONTRACT_KEYS = {
    "recall",
    "precision",
    "recall_ci",
    "precision_ci",
    "depth_err_mm_mean",
    "depth_err_pct_mean",
    "area_err_pct_mean",
    "volume_err_pct_mean",
    "severity_fhwa_agreement",
    "position_err_m_mean",
    "duplicates",
    "matched",
    "truth",
    "found",
    "false_positives",
}


def test_eval_drives_prints_the_contract_keys(tmp_path: Path) -> None:
    cfgpath = make_config(tmp_path)
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "edge",
            "eval",
            "--drives",
            "1",
            "--speeds",
            "30",
            "--potholes",
            "2",
            "--pipeline",
            "fusion",
            "--json",
            "--work",
            str(tmp_path / "work"),
            "--config",
            str(cfgpath),
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=400,
    )
    assert out.returncode == 0, out.stderr[-2000:]
    res = json.loads(out.stdout)
    assert set(res["pipelines"]) == {"fusion"}
    drive = res["drives"][0]
    assert drive["play_rc"] == 0 and drive["sent"]["udp"] > 100
    assert "service-fusion" in drive["processes"] and "service-tracker" in drive["processes"]
    fig = res["pipelines"]["fusion"]
    assert fig is not None and set(fig) >= CONTRACT_KEYS
    assert fig["truth"] == 2
    assert 0.0 <= fig["recall"] <= 1.0 and fig["found"] == drive["fusion_found"]
