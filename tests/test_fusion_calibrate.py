"""`pothole calibrate`: lidar-camera from correspondences, lidar-ground from a pcap, bad inputs named."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from edge.config import load_config, shipped_config_path
from edge.frames import camera_matrix, extrinsic_rt, vehicle_to_optical
from tools.calibrate import solve_lidar_camera

ROOT = Path(__file__).resolve().parent.parent


def _correspondences(n: int = 12, noise_px: float = 0.3) -> np.ndarray:
    cfg = load_config(shipped_config_path())
    cam, lidar = cfg.camera["front"], cfg.lidar["roof"]
    rng = np.random.default_rng(5)
    veh = np.column_stack([rng.uniform(4, 15, n), rng.uniform(-2, 2, n), rng.uniform(0.0, 1.2, n)])
    lr, lt = extrinsic_rt(lidar.extrinsic)
    lid = (veh - lt) @ lr  # vehicle -> LiDAR frame
    t = vehicle_to_optical(cam.extrinsic)
    p = veh @ t[:3, :3].T + t[:3, 3]
    uv = (p @ camera_matrix(cam.intrinsics).T)[:, :2] / p[:, 2:3] + rng.normal(0, noise_px, (n, 2))
    return np.column_stack([lid, uv])


def test_lidar_camera_recovers_the_camera_extrinsic() -> None:
    cfg = load_config(shipped_config_path())
    cam, lidar = cfg.camera["front"], cfg.lidar["roof"]
    res = solve_lidar_camera(_correspondences(), camera_matrix(cam.intrinsics), np.zeros(5),
                             *extrinsic_rt(lidar.extrinsic))  # fmt: skip
    assert res["xyz_m"] == pytest.approx(list(cam.extrinsic.xyz_m), abs=0.05)
    assert res["rpy_deg"] == pytest.approx(list(cam.extrinsic.rpy_deg), abs=0.3)
    assert float(res["rms_px"]) < 1.0  # type: ignore[arg-type]


def test_cli_lidar_camera_prints_toml_and_names_bad_files(tmp_path: Path) -> None:
    f = tmp_path / "pts.csv"
    f.write_text("x,y,z,u,v\n" + "\n".join(",".join(f"{v:.6f}" for v in r) for r in _correspondences()))
    out = subprocess.run([sys.executable, "-m", "edge", "calibrate", "lidar-camera", "--points", str(f), "--json"],
                         cwd=ROOT, capture_output=True, text=True, timeout=60)  # fmt: skip
    assert out.returncode == 0, out.stderr
    res = json.loads(out.stdout)
    assert res["toml"].startswith("[camera.front]\nextrinsic = { xyz_m = [1.6") and res["inliers"] >= 10
    bad = tmp_path / "few.csv"
    bad.write_text("1,2,3,4,5\n")
    out = subprocess.run([sys.executable, "-m", "edge", "calibrate", "lidar-camera", "--points", str(bad)],
                         cwd=ROOT, capture_output=True, text=True, timeout=60)  # fmt: skip
    assert out.returncode == 2 and "few.csv" in out.stderr and "at least 6" in out.stderr


def test_cli_lidar_ground_from_a_simulated_pcap(tmp_path: Path) -> None:
    drive = tmp_path / "d"
    subprocess.run([sys.executable, "-m", "edge", "sim", "render", "--random", "1", "--length-m", "40",
                    "--speed-mph", "20", "--seed", "3", "--out", str(drive), "--sensors", "lidar"],
                   check=True, cwd=ROOT, timeout=120, capture_output=True)  # fmt: skip
    out = subprocess.run([sys.executable, "-m", "edge", "calibrate", "lidar-ground", "--pcap",
                          str(drive / "lidar.pcap"), "--sweeps", "8", "--json"],
                         cwd=ROOT, capture_output=True, text=True, timeout=60)  # fmt: skip
    assert out.returncode == 0, out.stderr
    res = json.loads(out.stdout)
    assert res["height_m"] == pytest.approx(1.9, abs=0.03) and res["pitch_deg"] == pytest.approx(15.0, abs=0.4)
