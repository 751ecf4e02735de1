"""`pothole calibrate`: lidar-camera from correspondences, lidar-ground from a pcap, bad inputs named."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from edge.config import load_config, shipped_config_path
from edge.transforms import camera_matrix, extrinsic_rt, vehicle_to_optical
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
    res = solve_lidar_camera(
        _correspondences(), camera_matrix(cam.intrinsics), np.zeros(5), *extrinsic_rt(lidar.extrinsic)
    )
    assert res["xyz_m"] == pytest.approx(list(cam.extrinsic.xyz_m), abs=0.05)
    assert res["rpy_deg"] == pytest.approx(list(cam.extrinsic.rpy_deg), abs=0.3)
    assert float(res["rms_px"]) < 1.0  # type: ignore[arg-type]


def test_cli_lidar_camera_prints_toml_and_names_bad_files(tmp_path: Path) -> None:
    f = tmp_path / "pts.csv"
    f.write_text("x,y,z,u,v\n" + "\n".join(",".join(f"{v:.6f}" for v in r) for r in _correspondences()))
    out = subprocess.run(
        [sys.executable, "-m", "edge", "calibrate", "lidar-camera", "--points", str(f), "--json"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 0, out.stderr
    res = json.loads(out.stdout)
    assert res["toml"].startswith("[camera.front]\nextrinsic = { xyz_m = [1.6") and res["inliers"] >= 10
    bad = tmp_path / "few.csv"
    bad.write_text("1,2,3,4,5\n")
    out = subprocess.run(
        [sys.executable, "-m", "edge", "calibrate", "lidar-camera", "--points", str(bad)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 2 and "few.csv" in out.stderr and "at least 6" in out.stderr


def test_cli_lidar_ground_from_a_simulated_pcap(tmp_path: Path) -> None:
    drive = tmp_path / "d"
    subprocess.run(
        [
            sys.executable,
            "-m",
            "edge",
            "sim",
            "render",
            "--random",
            "1",
            "--length-m",
            "40",
            "--speed-mph",
            "20",
            "--seed",
            "3",
            "--out",
            str(drive),
            "--sensors",
            "lidar",
        ],
        check=True,
        cwd=ROOT,
        timeout=120,
        capture_output=True,
    )
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "edge",
            "calibrate",
            "lidar-ground",
            "--pcap",
            str(drive / "lidar.pcap"),
            "--sweeps",
            "8",
            "--json",
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 0, out.stderr
    res = json.loads(out.stdout)
    assert res["height_m"] == pytest.approx(1.9, abs=0.03) and res["pitch_deg"] == pytest.approx(15.0, abs=0.4)


# --- board calibration (`lidar-camera --board`): a checkerboard seen by the camera and the LiDAR ----------------
#
# The scene: the shipped LiDAR mount, a TRUE camera extrinsic that differs from the config's, a 7x5 (inner
# corners) board of 9 cm squares on a 0.9 x 0.72 m white panel at 3.5-5 m in several orientations. The image is
# the board's squares drawn as polygons from their projected corners (4x supersampled, area-averaged, blurred,
# noisy, on a textured background); the cloud is the VLP-32C-like beam pattern ray-cast onto the panel (1.5 cm
# range noise) plus clutter in the crop box and a stand under the board.

BOARD = (7, 5)
SQUARE_M = 0.09
MARGIN_M = 0.09
TRUE_CAM_XYZ = (1.55, 0.12, 1.42)
TRUE_CAM_RPY = (1.5, 8.0, -2.5)
# board centre (vehicle frame, m) and yaw, pitch, in-plane roll (deg) of its normal
BOARD_POSES = [
    (4.0, 0.7, 1.1, 38.0, 15.0, 0.0),
    (4.5, -0.8, 1.2, -40.0, -10.0, 6.0),
    (3.6, 0.0, 0.9, 4.0, 38.0, -5.0),
    (4.8, 0.3, 1.45, 15.0, -35.0, 10.0),
    (4.3, -0.3, 1.0, -30.0, 28.0, -8.0),
    (4.4, 0.5, 1.25, 32.0, -25.0, 3.0),
]
HELD_OUT_POSE = (4.2, 0.4, 1.15, -12.0, 15.0, 4.0)  # not used to calibrate: the "known object"


def _board_frame(pose: tuple[float, ...]) -> tuple[np.ndarray, np.ndarray]:
    """(R board -> vehicle, board origin = first inner corner in the vehicle frame)."""
    from edge.transforms import rpy_matrix

    x, y, z, yaw, pitch, roll = pose
    base = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])  # columns: board x, y, z in vehicle
    r = rpy_matrix(np.radians(roll), np.radians(pitch), np.radians(yaw)) @ base
    cols, rows = BOARD
    centre_b = np.array([(cols - 1) * SQUARE_M / 2, (rows - 1) * SQUARE_M / 2, 0.0])
    return r, np.array([x, y, z]) - r @ centre_b


def _true_optical() -> tuple[np.ndarray, np.ndarray]:
    from edge.config import Extrinsic

    t = vehicle_to_optical(Extrinsic(xyz_m=TRUE_CAM_XYZ, rpy_deg=TRUE_CAM_RPY))
    return t[:3, :3], t[:3, 3]


def _render_board_image(pose: tuple[float, ...], k: np.ndarray, size: tuple[int, int], seed: int) -> np.ndarray:
    import cv2

    ss = 4
    w, h = size
    rng = np.random.default_rng(seed)
    r_bv, o_bv = _board_frame(pose)
    r_ov, t_ov = _true_optical()

    def px(board_xy: np.ndarray) -> np.ndarray:  # board (x, y) -> supersampled fixed-point pixels
        pb = np.column_stack([board_xy, np.zeros(len(board_xy))])
        pc = (pb @ r_bv.T + o_bv) @ r_ov.T + t_ov
        assert (pc[:, 2] > 0.5).all()
        uv = (pc @ k.T)[:, :2] / pc[:, 2:3]
        return np.round((uv * ss + (ss - 1) / 2) * 16).astype(np.int32)

    bg = cv2.resize(
        rng.uniform(60, 170, (h // 40, w // 40)).astype(np.float32), (w * ss, h * ss), interpolation=cv2.INTER_CUBIC
    )
    img = np.clip(bg, 0, 255).astype(np.uint8)
    cols, rows = BOARD
    m = MARGIN_M + SQUARE_M
    panel = np.array(
        [
            [-m, -m],
            [(cols - 1) * SQUARE_M + m, -m],
            [(cols - 1) * SQUARE_M + m, (rows - 1) * SQUARE_M + m],
            [-m, (rows - 1) * SQUARE_M + m],
        ]
    )
    pp = px(panel)
    assert (pp >= 0).all() and (pp[:, 0] < w * ss * 16).all() and (pp[:, 1] < h * ss * 16).all(), "board off-image"
    cv2.fillPoly(img, [pp], 235, lineType=cv2.LINE_8, shift=4)
    for i in range(-1, cols):
        for j in range(-1, rows):
            if (i + j) % 2:
                continue
            sq = np.array([[i, j], [i + 1, j], [i + 1, j + 1], [i, j + 1]], dtype=np.float64) * SQUARE_M
            cv2.fillPoly(img, [px(sq)], 25, lineType=cv2.LINE_8, shift=4)
    small = cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA).astype(np.float32)
    small = np.asarray(cv2.GaussianBlur(small, (0, 0), 0.7)) + rng.normal(0, 2.0, small.shape)
    return np.clip(small, 0, 255).astype(np.uint8)


def _board_cloud(pose: tuple[float, ...], seed: int, range_noise_m: float = 0.015) -> np.ndarray:
    """The LiDAR-frame cloud cropped around the board: ray-cast panel hits, clutter and a stand."""
    cfg = load_config(shipped_config_path())
    lr, lt = extrinsic_rt(cfg.lidar["roof"].extrinsic)
    rng = np.random.default_rng(seed)
    r_bv, o_bv = _board_frame(pose)
    r_bl, o_bl = lr.T @ r_bv, lr.T @ (o_bv - lt)  # board -> LiDAR
    n = r_bl[:, 2]
    el = np.radians(np.linspace(-25.0, 15.0, 32))
    az = np.radians(np.arange(-70.0, 70.0, 0.2))
    e, a = np.meshgrid(el, az, indexing="ij")
    d = np.column_stack([(np.cos(e) * np.cos(a)).ravel(), (np.cos(e) * np.sin(a)).ravel(), np.sin(e).ravel()])
    s = (n @ o_bl) / (d @ n)
    hit = d * s[:, None]
    local = (hit - o_bl) @ r_bl  # board coordinates
    cols, rows = BOARD
    m = MARGIN_M + SQUARE_M
    on = (
        (s > 0)
        & (local[:, 0] >= -m)
        & (local[:, 0] <= (cols - 1) * SQUARE_M + m)
        & (local[:, 1] >= -m)
        & (local[:, 1] <= (rows - 1) * SQUARE_M + m)
    )
    board = d[on] * (s[on] + rng.normal(0.0, range_noise_m, int(on.sum())))[:, None]
    centre = o_bl + r_bl @ np.array([(cols - 1) * SQUARE_M / 2, (rows - 1) * SQUARE_M / 2, 0.0])
    clutter = centre + rng.uniform(-1.0, 1.0, (250, 3))
    low = r_bl @ np.array([(cols - 1) * SQUARE_M / 2, (rows - 1) * SQUARE_M + m, 0.0]) + o_bl  # bottom edge
    stand = low + np.outer(np.linspace(0.02, 0.6, 60), lr.T @ np.array([0.0, 0.0, -1.0])) + rng.normal(0, 0.01, (60, 3))
    pts = np.vstack([board, clutter, stand])
    return pts[rng.permutation(len(pts))]


def _true_corners_lidar(pose: tuple[float, ...]) -> np.ndarray:
    cfg = load_config(shipped_config_path())
    lr, lt = extrinsic_rt(cfg.lidar["roof"].extrinsic)
    r_bv, o_bv = _board_frame(pose)
    cols, rows = BOARD
    objp = np.zeros((cols * rows, 3))
    objp[:, :2] = np.mgrid[0:cols, 0:rows].T.reshape(-1, 2) * SQUARE_M
    return (objp @ r_bv.T + o_bv - lt) @ lr


def _write_cloud(path: Path, pts: np.ndarray) -> None:
    from edge.geometry.cloud_io import write_ply

    if path.suffix == ".ply":
        write_ply(path, pts)
    elif path.suffix == ".pcd":
        head = (
            f"# .PCD v0.7\nVERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH {len(pts)}\n"
            f"HEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {len(pts)}\nDATA ascii\n"
        )
        path.write_text(head + "\n".join(f"{x:.5f} {y:.5f} {z:.5f}" for x, y, z in pts) + "\n")
    else:
        np.save(path, pts)


def _write_pose(d: Path, name: str, pose: tuple[float, ...], seed: int, ext: str = ".npy") -> tuple[Path, Path]:
    import cv2

    cfg = load_config(shipped_config_path())
    cam = cfg.camera["front"]
    img = _render_board_image(pose, camera_matrix(cam.intrinsics), (cam.width, cam.height), seed)
    ip, cp = d / f"{name}.png", d / f"{name}{ext}"
    assert cv2.imwrite(str(ip), img)
    _write_cloud(cp, _board_cloud(pose, seed + 1000))
    return ip, cp


def _pairs_file(path: Path, pairs: list[tuple[Path, Path]]) -> Path:
    path.write_text(
        "image,cloud\n# one row per board pose\n" + "\n".join(f"{i.name},{c.name}" for i, c in pairs) + "\n"
    )
    return path


def _calibrate_board(pairs: Path, *extra: str) -> subprocess.CompletedProcess[str]:
    cmd = [
        sys.executable,
        "-m",
        "edge",
        "calibrate",
        "lidar-camera",
        "--board",
        f"{BOARD[0]}x{BOARD[1]}",
        "--square-m",
        str(SQUARE_M),
        "--pairs",
        str(pairs),
        *extra,
    ]
    return subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=120)


@pytest.fixture(scope="module")
def board_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The six calibration poses (clouds as .npy, one .ply, one .pcd), the held-out pose, and the bad inputs."""
    d = tmp_path_factory.mktemp("board")
    exts = [".npy", ".ply", ".npy", ".pcd", ".npy", ".npy"]
    pairs = [_write_pose(d, f"pose{i}", p, 10 + i, exts[i]) for i, p in enumerate(BOARD_POSES)]
    _pairs_file(d / "pairs.csv", pairs)
    _write_pose(d, "held_out", HELD_OUT_POSE, 99)
    # the board absent from the second image (a plain textured wall)
    import cv2

    blank = np.full((720, 1280), 120, np.uint8) + np.random.default_rng(1).integers(0, 20, (720, 1280), dtype=np.uint8)
    assert cv2.imwrite(str(d / "no_board.png"), blank)
    _pairs_file(d / "absent.csv", [pairs[0], (d / "no_board.png", pairs[1][1]), *pairs[2:]])
    # three poses at different places, the board always turned the same way: parallel normals
    same = [
        _write_pose(d, f"par{i}", (x, y, z, 20.0, 10.0, 0.0), 50 + i)
        for i, (x, y, z) in enumerate([(4.0, 0.5, 1.1), (4.6, -0.6, 1.3), (3.8, 0.0, 0.9)])
    ]
    _pairs_file(d / "parallel.csv", same)
    # a cloud that missed the board (a few stray points)
    np.save(d / "sparse.npy", np.random.default_rng(2).uniform(2.0, 4.0, (12, 3)))
    _pairs_file(d / "sparse.csv", [pairs[0], pairs[1], (pairs[2][0], d / "sparse.npy"), *pairs[3:]])
    # a crop that missed the board but holds a wall (a dense plane 1.5 m beside it): a plane, not the board
    wall_pose = (BOARD_POSES[3][0] + 0.5, BOARD_POSES[3][1] + 1.5, *BOARD_POSES[3][2:])
    wall = _board_cloud(wall_pose, 7)
    np.save(d / "wall.npy", wall)
    _pairs_file(d / "wall.csv", [*pairs[:3], (pairs[3][0], d / "wall.npy"), *pairs[4:]])
    return d


@pytest.fixture(scope="module")
def board_result(board_dir: Path) -> dict[str, object]:
    out = _calibrate_board(board_dir / "pairs.csv", "--json")
    assert out.returncode == 0, out.stderr
    res: dict[str, object] = json.loads(out.stdout)
    return res


def test_board_calibration_recovers_the_camera_extrinsic(board_result: dict[str, object]) -> None:
    cfg = load_config(shipped_config_path())
    # the truth is not the config's camera extrinsic (the tool never reads that): 1.5 deg roll, 2.5 deg yaw off
    assert max(abs(a - b) for a, b in zip(TRUE_CAM_RPY, cfg.camera["front"].extrinsic.rpy_deg, strict=True)) > 2
    assert board_result["xyz_m"] == pytest.approx(list(TRUE_CAM_XYZ), abs=0.02)
    assert board_result["rpy_deg"] == pytest.approx(list(TRUE_CAM_RPY), abs=0.5)
    poses = board_result["poses"]
    assert isinstance(poses, list) and len(poses) == len(BOARD_POSES)
    for q in poses:
        # 1.5 cm range noise along oblique rays: the board points' plane residual is ~1-1.5 cm RMS, unbiased
        assert 5.0 < q["plane_rms_mm"] < 20.0 and abs(q["plane_offset_mm"]) < 3.0, q
        assert q["corner_rms_px"] < 1.0 and q["plane_angle_deg"] < 1.0 and q["board_points"] >= 100, q
    assert board_result["ok"] is True


def test_board_calibration_toml_round_trips_through_the_config_loader(
    board_result: dict[str, object], tmp_path: Path
) -> None:
    import tomllib

    import tomli_w

    block = tomllib.loads(str(board_result["toml"]))
    ext = block["camera"]["front"]["extrinsic"]
    assert ext["xyz_m"] == pytest.approx(board_result["xyz_m"], abs=1e-4)
    assert ext["rpy_deg"] == pytest.approx(board_result["rpy_deg"], abs=1e-3)
    raw = tomllib.loads(shipped_config_path().read_text(encoding="utf-8"))
    raw["camera"]["front"]["extrinsic"] = ext
    f = tmp_path / "vehicle.toml"
    f.write_text(tomli_w.dumps(raw), encoding="utf-8")
    got = load_config(f).camera["front"].extrinsic
    assert list(got.xyz_m) == ext["xyz_m"] and list(got.rpy_deg) == ext["rpy_deg"]


def _corner_error_px(
    ext_xyz: tuple[float, ...], ext_rpy: tuple[float, ...], lidar_pts: np.ndarray, detected: np.ndarray
) -> float:
    from edge.config import Extrinsic

    cfg = load_config(shipped_config_path())
    lr, lt = extrinsic_rt(cfg.lidar["roof"].extrinsic)
    t = vehicle_to_optical(Extrinsic(xyz_m=ext_xyz, rpy_deg=ext_rpy))  # type: ignore[arg-type]
    pc = (lidar_pts @ lr.T + lt) @ t[:3, :3].T + t[:3, 3]
    uv = (pc @ camera_matrix(cfg.camera["front"].intrinsics).T)[:, :2] / pc[:, 2:3]
    # findChessboardCorners may start from either end of a symmetric board
    return min(float(np.sqrt(np.mean(np.sum((uv - det) ** 2, axis=1)))) for det in (detected, detected[::-1]))


def test_board_calibration_measures_a_known_object(board_result: dict[str, object], board_dir: Path) -> None:
    """As Talha et al. checked theirs: a known object (a board pose NOT used to calibrate), its corners placed
    by the LiDAR (the board's corner layout on the LiDAR's plane fit), projected with the recovered extrinsic,
    lands on the corners the camera detects."""
    import cv2

    from edge.geometry.board_calibration import board_from_cloud, find_board_corners

    img = cv2.imread(str(board_dir / "held_out.png"), cv2.IMREAD_GRAYSCALE)
    assert img is not None
    detected = find_board_corners(img, *BOARD)
    assert detected is not None
    plane = board_from_cloud(np.load(board_dir / "held_out.npy")).plane
    corners = _true_corners_lidar(HELD_OUT_POSE)
    on_plane = corners - np.outer(corners @ plane.normal - plane.distance, plane.normal)
    assert np.abs(on_plane - corners).max() < 0.01  # the LiDAR's plane holds the board within 1 cm
    xyz = tuple(float(v) for v in board_result["xyz_m"])  # type: ignore[attr-defined]
    rpy = tuple(float(v) for v in board_result["rpy_deg"])  # type: ignore[attr-defined]
    err = _corner_error_px(xyz, rpy, on_plane, detected)
    assert err < 4.0, err  # 0.1 deg is 1.7 px at f = 1000 px
    # the check has teeth: the same extrinsic turned 0.5 deg in yaw (the tolerance above) misses by ~8.7 px
    turned = (rpy[0], rpy[1], rpy[2] + 0.5)
    assert _corner_error_px(xyz, turned, on_plane, detected) > 6.0


def test_board_calibration_names_the_file_and_pose_it_cannot_use(board_dir: Path) -> None:
    out = _calibrate_board(board_dir / "absent.csv")
    assert out.returncode == 2 and "no_board.png" in out.stderr and "pose 2" in out.stderr, out.stderr
    assert "no 7x5 checkerboard" in out.stderr
    out = _calibrate_board(board_dir / "parallel.csv")
    assert out.returncode == 2 and "parallel.csv" in out.stderr and "(nearly) parallel" in out.stderr, out.stderr
    out = _calibrate_board(board_dir / "sparse.csv")
    assert out.returncode == 2 and "sparse.npy" in out.stderr and "pose 3" in out.stderr, out.stderr
    out = _calibrate_board(board_dir / "wall.csv")
    assert out.returncode == 2 and "wall.npy" in out.stderr and "pose 4" in out.stderr, out.stderr
    assert "does not hold this board" in out.stderr
    out = _calibrate_board(board_dir / "missing.csv")
    assert out.returncode == 2 and "missing.csv" in out.stderr
    two = _pairs_file(board_dir / "two.csv", [(board_dir / "pose0.png", board_dir / "pose0.npy")] * 2)
    out = _calibrate_board(two)
    assert out.returncode == 2 and "two.csv" in out.stderr and "at least 3" in out.stderr, out.stderr


def test_plane_to_plane_solve_is_exact_on_noiseless_planes_and_refuses_one_axis_turns() -> None:
    from edge.geometry.board_calibration import (
        DegenerateNormalsError,
        check_normals,
        rotation_from_normals,
        translation_from_distances,
    )
    from edge.transforms import rpy_matrix

    rng = np.random.default_rng(4)
    r = rpy_matrix(0.3, -0.2, 1.1)
    t = np.array([0.4, -0.25, 0.1])
    n_l = rng.normal(size=(5, 3))
    n_l /= np.linalg.norm(n_l, axis=1, keepdims=True)
    d_l = rng.uniform(2.0, 6.0, 5)
    n_c = n_l @ r.T
    d_c = d_l + n_c @ t
    assert rotation_from_normals(n_l, n_c) == pytest.approx(r, abs=1e-12)
    assert translation_from_distances(n_c, d_c, d_l) == pytest.approx(t, abs=1e-12)
    turned = np.array([[np.cos(a), np.sin(a), 0.0] for a in np.radians([-30.0, 0.0, 25.0, 40.0])])  # about z only
    with pytest.raises(DegenerateNormalsError, match="one plane"):
        check_normals(turned)
    with pytest.raises(DegenerateNormalsError, match="parallel"):
        check_normals(np.tile([0.0, 0.0, 1.0], (4, 1)))
