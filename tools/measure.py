"""`pothole measure CLOUD`: potholes in a point-cloud file by the 3D-profile method (Pan et al.).

For a cloud from a stereo rig, structure from motion or a laser scan: PLY, PCD or .npy (x, y, z).
stdout carries only the table (or the JSON object); errors go to stderr with exit code 2.
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from edge.geometry.cloud_io import read_cloud
from edge.geometry.errors import GeometryError
from edge.geometry.profile import ProfileConfig, measure_cloud

_UNITS = {"m": 1.0, "mm": 0.001}


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("cloud", metavar="CLOUD", help="point cloud file: .ply, .pcd or .npy (x, y, z)")
    parser.add_argument("--json", action="store_true", help="one JSON object with a list 'potholes'")
    parser.add_argument("--units", choices=sorted(_UNITS), default="m", help="units of the file's coordinates")
    parser.add_argument("--up", default="0,0,1", help="the up direction in the file's frame, as x,y,z (default +z)")
    parser.add_argument("--grid-m", type=int, default=None, help="grid rows M (default: median cell holds >= 3 points)")
    parser.add_argument(
        "--road-z",
        type=float,
        default=None,
        help="the road is the plane z = ROAD_Z (file units, normal = --up): no PCA or RANSAC, e.g. a scanned cast",
    )
    parser.add_argument(
        "--invert", action="store_true", help="negate heights along --up first (a cast of a pothole is its inverse)"
    )


def _parse_up(text: str) -> np.ndarray:
    try:
        vals = [float(v) for v in text.split(",")]
    except ValueError:
        raise GeometryError(f"--up must be three numbers x,y,z; got {text!r}") from None
    up = np.array(vals)
    if up.shape != (3,) or not np.isfinite(up).all() or not np.linalg.norm(up) > 0:
        raise GeometryError(f"--up must be a non-zero vector x,y,z; got {text!r}")
    return up / np.linalg.norm(up)


def _row(v: float | None, scale: float, fmt: str) -> str:
    return "-" if v is None else format(v * scale, fmt)


def run(args: argparse.Namespace) -> int:
    try:
        up = _parse_up(args.up)
        cloud = read_cloud(args.cloud)
        pts = cloud.points * _UNITS[args.units]
        if args.invert:
            pts = pts - 2.0 * np.outer(pts @ up, up)
        road = None
        if args.road_z is not None:
            z0 = float(args.road_z) * _UNITS[args.units] * (-1.0 if args.invert else 1.0)
            road = (up, -z0)
        cfg = ProfileConfig(grid_m=args.grid_m)
        res = measure_cloud(pts, up=up, colors=cloud.colors, road_plane=road, config=cfg)
    except GeometryError as exc:
        print(f"pothole measure: {exc}", file=sys.stderr)
        return 2
    if args.json:
        out = {
            "cloud": str(args.cloud),
            "n_points": int(pts.shape[0]),
            "grid_step_m": res.step_m,
            "grid_shape": list(res.depth.shape),
            "road_noise_m": res.sigma_cell_m,
            "threshold_m": res.threshold_m,
            "reason": res.reason,
            "potholes": [p.as_dict() for p in res.potholes],
        }
        json.dump(out, sys.stdout, indent=1)
        sys.stdout.write("\n")
        return 0
    print(
        f"# {args.cloud}: {pts.shape[0]} points, grid {res.depth.shape[0]} x {res.depth.shape[1]}, "
        f"step {res.step_m * 1000:.2f} mm, road noise {res.sigma_cell_m * 1000:.2f} mm/cell, "
        f"threshold {res.threshold_m * 1000:.2f} mm"
    )
    if not res.potholes:
        print(f"# {res.reason}")
        return 0
    print(
        f"{'#':>2} {'depth_max_mm':>12} {'depth_mean_mm':>13} {'area_m2':>10} {'volume_l':>9} {'hull_l':>8} "
        f"{'length_m':>8} {'width_m':>7} {'fhwa':>8} {'astm':>4}"
    )
    for k, p in enumerate(res.potholes, 1):
        print(
            f"{k:>2} {p.depth_max_m * 1000:12.1f} {p.depth_mean_m * 1000:13.1f} {p.area_m2:10.5f} "
            f"{p.volume_m3 * 1000:9.4f} {p.volume_hull_m3 * 1000:8.4f} {p.length_m:8.3f} {p.width_m:7.3f} "
            f"{p.severity_fhwa or '-':>8} {p.severity_astm or '-':>4}"
        )
    return 0
