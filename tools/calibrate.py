"""`pothole calibrate lidar-camera | lidar-ground | camera`: the calibrations the fusion pipeline relies on.

* ``lidar-camera --points FILE``: the camera's extrinsic from >= 6 LiDAR-to-pixel correspondences (a CSV or
  JSON of rows x, y, z (LiDAR frame, metres), u, v (pixels)): cv2.solvePnPRansac with the config's intrinsics,
  then the camera pose in the vehicle frame through the LiDAR's extrinsic. Prints the reprojection error and
  the TOML block for ``[camera.NAME].extrinsic``. Check it as Talha et al. did: measure known objects.
* ``lidar-camera --board COLSxROWS --square-m S --pairs FILE``: the same extrinsic from >= 3 poses of a
  checkerboard seen by both sensors (FILE: rows image, cloud; the cloud in the LiDAR frame, cropped around the
  board, .npy / .ply / .pcd): the board plane from the image corners and from the cloud per pose, rotation
  from the normals, translation from the distances, a joint point-to-plane refinement
  (:mod:`edge.geometry.board_calibration`). Prints the per-pose plane residuals (mm), the board-corner error
  (px) with the LiDAR plane, and the same TOML block.
* ``lidar-ground --pcap FILE``: the LiDAR's height, pitch and roll above flat road from a recording (every
  sweep's road plane in the sensor frame, robustly refitted); prints them beside the config's and the TOML
  block for ``[lidar.NAME].extrinsic`` (x, y and yaw kept from the config).
* ``camera --images GLOB --board COLSxROWS --square-m S``: intrinsics from checkerboard images
  (cv2.calibrateCamera); prints the RMS error and the ``intrinsics`` TOML.
Exit code 0 on success, 2 with a message naming the input when it cannot calibrate.
"""

from __future__ import annotations

import argparse
import csv
import glob
import json
import math
from pathlib import Path

import cv2
import numpy as np

from edge.cli.common import CliError, config_from, fail
from edge.config.schema import CameraConfig, Config
from edge.transforms import OPTICAL_FROM_BODY, camera_matrix, dist_coeffs, extrinsic_rt, rpy_from_matrix, rpy_matrix


def configure(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="what", required=True)
    lc = sub.add_parser("lidar-camera", help="camera extrinsic from LiDAR-pixel correspondences or a checkerboard")
    src = lc.add_mutually_exclusive_group(required=True)
    src.add_argument("--points", help="CSV or JSON rows x, y, z, u, v (>= 6)")
    src.add_argument("--board", help="checkerboard inner corners COLSxROWS (with --square-m and --pairs)")
    lc.add_argument("--square-m", type=float, default=None, help="checkerboard square size (m), with --board")
    lc.add_argument(
        "--pairs",
        default=None,
        help="with --board: CSV / JSON rows image, cloud (>= 3 board poses; paths relative to FILE)",
    )
    lc.add_argument("--min-board-points", type=int, default=30, help="LiDAR board points needed per pose")
    lc.add_argument("--plane-threshold-m", type=float, default=0.05, help="RANSAC band of the LiDAR board plane")
    lc.add_argument(
        "--min-spread-deg",
        type=float,
        default=5.0,
        help="the board normals must spread at least this much about two axes",
    )
    lc.add_argument("--camera", default=None)
    lc.add_argument("--lidar", default=None)
    lc.add_argument("--max-error-px", type=float, default=3.0)
    lg = sub.add_parser("lidar-ground", help="LiDAR height, pitch and roll from flat road")
    lg.add_argument("--pcap", required=True)
    lg.add_argument("--lidar", default=None)
    lg.add_argument("--sweeps", type=int, default=50)
    cc = sub.add_parser("camera", help="camera intrinsics from checkerboard images")
    cc.add_argument("--images", required=True, help="a glob of image files")
    cc.add_argument("--board", required=True, help="inner corners COLSxROWS, e.g. 9x6")
    cc.add_argument("--square-m", type=float, required=True)
    for p in (lc, lg, cc):
        p.add_argument("--json", action="store_true")


def _fmt(v: tuple[float, ...] | list[float], nd: int = 4) -> str:
    return "[" + ", ".join(f"{x:.{nd}f}" for x in v) + "]"


def read_correspondences(path: str) -> np.ndarray:
    """(N, 5) x, y, z, u, v from a CSV (header optional) or a JSON list of 5-lists / objects."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as e:
        raise CliError(f"{p}: {e}") from None
    rows: list[list[float]] = []
    try:
        if p.suffix.lower() == ".json":
            data = json.loads(text)
            for i, item in enumerate(data):
                vals = [item[k] for k in "xyzuv"] if isinstance(item, dict) else list(item)
                if len(vals) != 5:
                    raise CliError(f"{p}: item {i}: expected x, y, z, u, v")
                rows.append([float(v) for v in vals])
        else:
            for i, r in enumerate(csv.reader(text.splitlines())):
                if not r or r[0].strip().startswith("#"):
                    continue
                try:
                    vals = [float(v) for v in r]
                except ValueError:
                    if i == 0:
                        continue  # a header
                    raise CliError(f"{p}: line {i + 1}: not numbers: {r}") from None
                if len(vals) != 5:
                    raise CliError(f"{p}: line {i + 1}: expected x, y, z, u, v; got {len(vals)} values")
                rows.append(vals)
    except (json.JSONDecodeError, KeyError, TypeError, ValueError) as e:
        raise CliError(f"{p}: {e}") from None
    a = np.asarray(rows, dtype=np.float64).reshape(-1, 5)
    if a.shape[0] < 6:
        raise CliError(f"{p}: {a.shape[0]} correspondences; solvePnP needs at least 6")
    if not np.isfinite(a).all():
        raise CliError(f"{p}: non-finite values")
    return a


def camera_extrinsic(
    r_ol: np.ndarray, t_ol: np.ndarray, lidar_r: np.ndarray, lidar_t: np.ndarray
) -> tuple[list[float], list[float]]:
    """The camera's extrinsic (xyz_m, rpy_deg: body -> vehicle) from LiDAR -> optical and the LiDAR's extrinsic."""
    # vehicle -> optical = (lidar -> optical) o (vehicle -> lidar)
    r_ov = r_ol @ lidar_r.T
    t_ov = t_ol - r_ov @ lidar_t
    r_cam = r_ov.T @ OPTICAL_FROM_BODY  # camera body -> vehicle
    t_cam = -r_cam @ OPTICAL_FROM_BODY.T @ t_ov
    roll, pitch, yaw = rpy_from_matrix(r_cam)
    return [float(v) for v in t_cam], [math.degrees(roll), math.degrees(pitch), math.degrees(yaw)]


def solve_lidar_camera(
    corr: np.ndarray, k: np.ndarray, dist: np.ndarray, lidar_r: np.ndarray, lidar_t: np.ndarray
) -> dict[str, object]:
    """Camera extrinsic (body -> vehicle) from LiDAR-frame points and their pixels."""
    obj = corr[:, :3].reshape(-1, 1, 3)
    img = corr[:, 3:5].reshape(-1, 1, 2)
    ok, rvec, tvec, inl = cv2.solvePnPRansac(
        obj, img, k, dist, reprojectionError=8.0, iterationsCount=500, flags=cv2.SOLVEPNP_ITERATIVE
    )
    if not ok or inl is None or len(inl) < 6:
        raise CliError("solvePnPRansac found no consistent pose (check the correspondences)")
    idx = inl.reshape(-1)
    rvec, tvec = cv2.solvePnPRefineLM(obj[idx], img[idx], k, dist, rvec, tvec)
    proj, _ = cv2.projectPoints(obj, rvec, tvec, k, dist)
    err = np.linalg.norm(proj.reshape(-1, 2) - corr[:, 3:5], axis=1)
    r_ol, _ = cv2.Rodrigues(rvec)  # lidar -> optical
    xyz, rpy = camera_extrinsic(r_ol, tvec.reshape(3), lidar_r, lidar_t)
    return {
        "xyz_m": xyz,
        "rpy_deg": rpy,
        "rms_px": float(np.sqrt(np.mean(err[idx] ** 2))),
        "max_px": float(err[idx].max()),
        "inliers": int(idx.size),
        "points": int(corr.shape[0]),
    }


def _pick(d: dict[str, object], name: str | None, what: str) -> str:
    if name is None:
        if not d:
            raise CliError(f"the config has no [{what}] section")
        return next(iter(d))
    if name not in d:
        raise CliError(f"the config has no [{what}.{name}]")
    return name


def _extrinsic_toml(cam_name: str, xyz: list[float], rpy: list[float]) -> str:
    return f"[camera.{cam_name}]\nextrinsic = {{ xyz_m = {_fmt(xyz)}, rpy_deg = {_fmt(rpy, 3)} }}"


def _lidar_camera(cfg: Config, args: argparse.Namespace) -> dict[str, object]:
    cam_name = _pick(dict(cfg.camera), args.camera, "camera")
    lidar_name = _pick(dict(cfg.lidar), args.lidar, "lidar")
    cam = cfg.camera[cam_name]
    lr, lt = extrinsic_rt(cfg.lidar[lidar_name].extrinsic)
    if args.board is not None:
        return _lidar_camera_board(cam_name, cam, lr, lt, args)
    res = solve_lidar_camera(
        read_correspondences(args.points), camera_matrix(cam.intrinsics), dist_coeffs(cam.intrinsics), lr, lt
    )
    res["toml"] = _extrinsic_toml(cam_name, res["xyz_m"], res["rpy_deg"])  # type: ignore[arg-type]
    res["ok"] = float(res["rms_px"]) <= args.max_error_px  # type: ignore[arg-type]
    return res


def _parse_board(text: str) -> tuple[int, int]:
    try:
        cols, rows = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise CliError(f"--board {text!r}: expected COLSxROWS, e.g. 9x6") from None
    if cols < 2 or rows < 2:
        raise CliError(f"--board {text!r}: at least 2x2 inner corners")
    return cols, rows


def read_pairs(path: str) -> list[tuple[Path, Path]]:
    """(image, cloud) per board pose from a CSV (``image,cloud`` per line; header and # comments allowed) or a
    JSON list of 2-lists / {"image", "cloud"} objects. Relative paths are taken from the file's folder."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as e:
        raise CliError(f"{p}: {e}") from None
    rows: list[tuple[str, str]] = []
    if p.suffix.lower() == ".json":
        try:
            data = json.loads(text)
            for i, item in enumerate(data):
                vals = [item["image"], item["cloud"]] if isinstance(item, dict) else list(item)
                if len(vals) != 2 or not all(isinstance(v, str) for v in vals):
                    raise CliError(f"{p}: item {i}: expected an image path and a cloud path")
                rows.append((vals[0], vals[1]))
        except (json.JSONDecodeError, KeyError, TypeError) as e:
            raise CliError(f"{p}: {e}") from None
    else:
        for i, r in enumerate(csv.reader(text.splitlines())):
            if not r or not "".join(r).strip() or r[0].strip().startswith("#"):
                continue
            vals = [v.strip() for v in r]
            if len(vals) != 2:
                raise CliError(f"{p}: line {i + 1}: expected image, cloud; got {len(vals)} values")
            if not rows and vals[0].lower() == "image" and vals[1].lower() == "cloud":
                continue  # a header
            rows.append((vals[0], vals[1]))
    if len(rows) < 3:
        raise CliError(f"{p}: {len(rows)} board poses; the board calibration needs at least 3")
    base = p.parent
    return [
        (base / a if not Path(a).is_absolute() else Path(a), base / b if not Path(b).is_absolute() else Path(b))
        for a, b in rows
    ]


def _lidar_camera_board(
    cam_name: str, cam: CameraConfig, lidar_r: np.ndarray, lidar_t: np.ndarray, args: argparse.Namespace
) -> dict[str, object]:
    from edge.geometry import board_calibration as bc
    from edge.geometry.cloud_io import read_cloud
    from edge.geometry.errors import GeometryError

    cols, rows = _parse_board(args.board)
    if args.square_m is None or not args.square_m > 0:
        raise CliError("--board needs --square-m S (the square size in metres, > 0)")
    if args.pairs is None:
        raise CliError("--board needs --pairs FILE (rows image, cloud: one per board pose)")
    pairs = read_pairs(args.pairs)
    k, dist = camera_matrix(cam.intrinsics), dist_coeffs(cam.intrinsics)
    objp = bc.board_object_points(cols, rows, args.square_m)
    views: list[bc.BoardView] = []
    clouds: list[bc.CloudBoard] = []
    for i, (img_path, cloud_path) in enumerate(pairs, start=1):
        where = f"pose {i} of {args.pairs}"
        img = cv2.imread(str(img_path), cv2.IMREAD_GRAYSCALE)
        if img is None:
            raise CliError(f"{img_path} ({where}): cannot read the image")
        if (img.shape[1], img.shape[0]) != (cam.width, cam.height):
            raise CliError(
                f"{img_path} ({where}): {img.shape[1]}x{img.shape[0]} image; camera.{cam_name}'s "
                f"intrinsics are for {cam.width}x{cam.height}"
            )
        corners = bc.find_board_corners(img, cols, rows)
        if corners is None:
            raise CliError(f"{img_path} ({where}): no {cols}x{rows} checkerboard found in the image")
        try:
            views.append(bc.board_view(corners, objp, k, dist))
        except GeometryError as e:
            raise CliError(f"{img_path} ({where}): {e}") from None
        try:
            pts = read_cloud(cloud_path).points
            clouds.append(
                bc.board_from_cloud(pts, threshold_m=args.plane_threshold_m, min_points=args.min_board_points)
            )
        except GeometryError as e:
            msg = str(e)
            if msg.startswith(str(cloud_path)):  # the loader names the file already
                msg = msg[len(str(cloud_path)) :].lstrip(": ")
            raise CliError(f"{cloud_path} ({where}): {msg}") from None
    try:
        cal = bc.calibrate_board(
            views, clouds, objp, k, dist, min_spread_deg=args.min_spread_deg, min_points=args.min_board_points
        )
    except bc.BoardPoseError as e:
        raise CliError(f"{pairs[e.pose][1]} (pose {e.pose + 1} of {args.pairs}): {e}") from None
    except GeometryError as e:
        raise CliError(f"{args.pairs}: {e}") from None
    xyz, rpy = camera_extrinsic(cal.rotation, cal.translation, lidar_r, lidar_t)
    poses = [
        {
            "pose": i,
            "image": str(img_path),
            "cloud": str(cloud_path),
            "board_points": pr.points,
            "cloud_points": cb.total,
            "lidar_plane_rms_mm": 1000 * cb.rms_m,
            "pnp_rms_px": v.rms_px,
            "plane_rms_mm": 1000 * pr.plane_rms_m,
            "plane_offset_mm": 1000 * pr.offset_m,
            "plane_angle_deg": pr.angle_deg,
            "corner_rms_px": pr.corner_rms_px,
            "corner_max_px": pr.corner_max_px,
            "board_distance_m": v.plane.distance,
        }
        for i, ((img_path, cloud_path), v, cb, pr) in enumerate(
            zip(pairs, views, clouds, cal.poses, strict=True), start=1
        )
    ]
    return {
        "xyz_m": xyz,
        "rpy_deg": rpy,
        "poses": poses,
        "plane_rms_mm": 1000 * cal.plane_rms_m,
        "corner_rms_px": cal.corner_rms_px,
        "corner_max_px": max(pr.corner_max_px for pr in cal.poses),
        "normal_spread_deg": list(cal.spread_deg),
        "iterations": cal.iterations,
        "lidar_to_optical": {"R": cal.rotation.tolist(), "t_m": cal.translation.tolist()},
        "toml": _extrinsic_toml(cam_name, xyz, rpy),
        "ok": cal.corner_rms_px <= args.max_error_px,
    }


def _lidar_ground(cfg: Config, args: argparse.Namespace) -> dict[str, object]:
    from drivers.velodyne_decode import ScanAssembler, packet_fault
    from drivers.velodyne_models import PRODUCT_BYTE
    from services.fusion_pipeline.ground import GroundError, mount_from_sensor_points
    from tools.sim.pcap import read_udp

    name = _pick(dict(cfg.lidar), args.lidar, "lidar")
    lc = cfg.lidar[name]
    try:
        packets = read_udp(args.pcap)
    except (OSError, ValueError) as e:
        raise CliError(f"{args.pcap}: {e}") from None
    asm = ScanAssembler(lc.model, lc.cut_angle_deg, lc.min_range_m, lc.max_range_m)
    product = PRODUCT_BYTE[asm.model.name]
    sweeps: list[np.ndarray] = []
    for ts, port, payload in packets:
        if port != lc.data_port or packet_fault(payload) is not None:
            continue
        scan = asm.feed(ts, payload, payload[1205] if len(payload) > 1205 else product)
        if scan is not None and scan.xyz.shape[0]:
            sweeps.append(scan.xyz)
            if len(sweeps) >= args.sweeps:
                break
    if not sweeps:
        raise CliError(f"{args.pcap}: no full sweep on data port {lc.data_port}")
    # the sensor frame is levelled by the configured yaw only (height, pitch and roll are what is measured)
    try:
        est = mount_from_sensor_points(sweeps)
    except GroundError as e:
        raise CliError(f"{args.pcap}: {e}") from None
    ex = lc.extrinsic
    xyz = (ex.xyz_m[0], ex.xyz_m[1], est.height_m)
    rpy = (est.roll_deg, est.pitch_deg, ex.rpy_deg[2])
    _ = rpy_matrix  # the convention of the printed angles: R = Rz(yaw) Ry(pitch) Rx(roll)
    return {
        "height_m": est.height_m,
        "pitch_deg": est.pitch_deg,
        "roll_deg": est.roll_deg,
        "sigma_m": est.sigma_m,
        "sweeps": est.sweeps,
        "config": {"height_m": ex.xyz_m[2], "pitch_deg": ex.rpy_deg[1], "roll_deg": ex.rpy_deg[0]},
        "toml": f"[lidar.{name}]\nextrinsic = {{ xyz_m = {_fmt(xyz)}, rpy_deg = {_fmt(rpy, 3)} }}",
        "ok": True,
    }


def _camera(args: argparse.Namespace) -> dict[str, object]:
    cols, rows = _parse_board(args.board)
    files = sorted(glob.glob(args.images))
    if not files:
        raise CliError(f"--images {args.images!r}: no file matches")
    objp = np.zeros((cols * rows, 3), np.float32)
    objp[:, :2] = np.mgrid[0:cols, 0:rows].T.reshape(-1, 2) * args.square_m
    obj_pts, img_pts = [], []
    size = None
    used = []
    for f in files:
        img = cv2.imread(f, cv2.IMREAD_GRAYSCALE)
        if img is None:
            continue
        size = img.shape[::-1]
        ok, corners = cv2.findChessboardCorners(img, (cols, rows))
        if not ok:
            continue
        corners = cv2.cornerSubPix(
            img, corners, (11, 11), (-1, -1), (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 1e-3)
        )
        obj_pts.append(objp)
        img_pts.append(corners)
        used.append(f)
    if len(obj_pts) < 3 or size is None:
        raise CliError(f"the board was found in {len(obj_pts)} of {len(files)} images; at least 3 are needed")
    rms, k, dist, _r, _t = cv2.calibrateCamera(obj_pts, img_pts, size, None, None)
    d = [float(v) for v in np.asarray(dist).reshape(-1)[:5]]
    return {
        "rms_px": float(rms),
        "images_used": len(used),
        "images": len(files),
        "width": size[0],
        "height": size[1],
        "fx": float(k[0, 0]),
        "fy": float(k[1, 1]),
        "cx": float(k[0, 2]),
        "cy": float(k[1, 2]),
        "dist": d,
        "toml": (
            f"intrinsics = {{ fx = {k[0, 0]:.2f}, fy = {k[1, 1]:.2f}, cx = {k[0, 2]:.2f}, cy = {k[1, 2]:.2f}, "
            f"dist = {_fmt(d, 6)} }}"
        ),
        "ok": True,
    }


def run(args: argparse.Namespace) -> int:
    try:
        if args.what == "camera":
            res = _camera(args)
        else:
            cfg = config_from(args)
            res = _lidar_camera(cfg, args) if args.what == "lidar-camera" else _lidar_ground(cfg, args)
    except CliError as exc:
        return fail(str(exc))
    if args.json:
        print(json.dumps(res, indent=1))
    else:
        for k, v in res.items():
            if k == "poses" and isinstance(v, list):
                print(
                    "poses: pose  board_pts  plane_rms_mm  offset_mm  angle_deg  corner_rms_px  corner_max_px  "
                    "pnp_rms_px  image"
                )
                for q in v:
                    print(
                        f"       {q['pose']:4d}  {q['board_points']:9d}  {q['plane_rms_mm']:12.1f}  "
                        f"{q['plane_offset_mm']:9.1f}  {q['plane_angle_deg']:9.2f}  {q['corner_rms_px']:13.2f}  "
                        f"{q['corner_max_px']:13.2f}  {q['pnp_rms_px']:10.2f}  {q['image']}"
                    )
            elif k not in ("toml", "lidar_to_optical"):
                print(f"{k}: {v}")
        print("\n" + str(res["toml"]))
    return 0 if res.get("ok") else 1
