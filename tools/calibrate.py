"""`pothole calibrate lidar-camera | lidar-ground | camera`: the calibrations the fusion pipeline relies on.

* ``lidar-camera --points FILE``: the camera's extrinsic from >= 6 LiDAR-to-pixel correspondences (a CSV or
  JSON of rows x, y, z (LiDAR frame, metres), u, v (pixels)): cv2.solvePnPRansac with the config's intrinsics,
  then the camera pose in the vehicle frame through the LiDAR's extrinsic. Prints the reprojection error and
  the TOML block for ``[camera.NAME].extrinsic``. Check it as Talha et al. did: measure known objects.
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
from edge.config.schema import Config
from edge.frames import OPTICAL_FROM_BODY, camera_matrix, dist_coeffs, extrinsic_rt, rpy_from_matrix, rpy_matrix


def configure(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="what", required=True)
    lc = sub.add_parser("lidar-camera", help="camera extrinsic from LiDAR-pixel correspondences")
    lc.add_argument("--points", required=True, help="CSV or JSON rows x, y, z, u, v (>= 6)")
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


def solve_lidar_camera(corr: np.ndarray, k: np.ndarray, dist: np.ndarray, lidar_r: np.ndarray,
                       lidar_t: np.ndarray) -> dict[str, object]:  # fmt: skip
    """Camera extrinsic (body -> vehicle) from LiDAR-frame points and their pixels."""
    obj = corr[:, :3].reshape(-1, 1, 3)
    img = corr[:, 3:5].reshape(-1, 1, 2)
    ok, rvec, tvec, inl = cv2.solvePnPRansac(obj, img, k, dist, reprojectionError=8.0, iterationsCount=500,
                                             flags=cv2.SOLVEPNP_ITERATIVE)  # fmt: skip
    if not ok or inl is None or len(inl) < 6:
        raise CliError("solvePnPRansac found no consistent pose (check the correspondences)")
    idx = inl.reshape(-1)
    rvec, tvec = cv2.solvePnPRefineLM(obj[idx], img[idx], k, dist, rvec, tvec)
    proj, _ = cv2.projectPoints(obj, rvec, tvec, k, dist)
    err = np.linalg.norm(proj.reshape(-1, 2) - corr[:, 3:5], axis=1)
    r_ol, _ = cv2.Rodrigues(rvec)  # lidar -> optical
    t_ol = tvec.reshape(3)
    # vehicle -> optical = (lidar -> optical) o (vehicle -> lidar)
    r_ov = r_ol @ lidar_r.T
    t_ov = t_ol - r_ov @ lidar_t
    r_cam = r_ov.T @ OPTICAL_FROM_BODY  # camera body -> vehicle
    t_cam = -r_cam @ OPTICAL_FROM_BODY.T @ t_ov
    roll, pitch, yaw = rpy_from_matrix(r_cam)
    return {
        "xyz_m": [float(v) for v in t_cam],
        "rpy_deg": [math.degrees(roll), math.degrees(pitch), math.degrees(yaw)],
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


def _lidar_camera(cfg: Config, args: argparse.Namespace) -> dict[str, object]:
    cam_name = _pick(dict(cfg.camera), args.camera, "camera")
    lidar_name = _pick(dict(cfg.lidar), args.lidar, "lidar")
    cam = cfg.camera[cam_name]
    lr, lt = extrinsic_rt(cfg.lidar[lidar_name].extrinsic)
    res = solve_lidar_camera(read_correspondences(args.points), camera_matrix(cam.intrinsics),
                             dist_coeffs(cam.intrinsics), lr, lt)  # fmt: skip
    res["toml"] = (f"[camera.{cam_name}]\nextrinsic = {{ xyz_m = {_fmt(res['xyz_m'])}, "  # type: ignore[arg-type]
                   f"rpy_deg = {_fmt(res['rpy_deg'], 3)} }}")  # type: ignore[arg-type]  # fmt: skip
    res["ok"] = float(res["rms_px"]) <= args.max_error_px  # type: ignore[arg-type]
    return res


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
        "height_m": est.height_m, "pitch_deg": est.pitch_deg, "roll_deg": est.roll_deg, "sigma_m": est.sigma_m,
        "sweeps": est.sweeps, "config": {"height_m": ex.xyz_m[2], "pitch_deg": ex.rpy_deg[1],
                                         "roll_deg": ex.rpy_deg[0]},
        "toml": f"[lidar.{name}]\nextrinsic = {{ xyz_m = {_fmt(xyz)}, rpy_deg = {_fmt(rpy, 3)} }}",
        "ok": True,
    }  # fmt: skip


def _camera(args: argparse.Namespace) -> dict[str, object]:
    try:
        cols, rows = (int(v) for v in args.board.lower().split("x"))
    except ValueError:
        raise CliError(f"--board {args.board!r}: expected COLSxROWS, e.g. 9x6") from None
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
        corners = cv2.cornerSubPix(img, corners, (11, 11), (-1, -1),
                                   (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 1e-3))  # fmt: skip
        obj_pts.append(objp)
        img_pts.append(corners)
        used.append(f)
    if len(obj_pts) < 3 or size is None:
        raise CliError(f"the board was found in {len(obj_pts)} of {len(files)} images; at least 3 are needed")
    rms, k, dist, _r, _t = cv2.calibrateCamera(obj_pts, img_pts, size, None, None)
    d = [float(v) for v in np.asarray(dist).reshape(-1)[:5]]
    return {
        "rms_px": float(rms), "images_used": len(used), "images": len(files), "width": size[0], "height": size[1],
        "fx": float(k[0, 0]), "fy": float(k[1, 1]), "cx": float(k[0, 2]), "cy": float(k[1, 2]), "dist": d,
        "toml": (f"intrinsics = {{ fx = {k[0, 0]:.2f}, fy = {k[1, 1]:.2f}, cx = {k[0, 2]:.2f}, cy = {k[1, 2]:.2f}, "
                 f"dist = {_fmt(d, 6)} }}"),
        "ok": True,
    }  # fmt: skip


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
            if k != "toml":
                print(f"{k}: {v}")
        print("\n" + str(res["toml"]))
    return 0 if res.get("ok") else 1
