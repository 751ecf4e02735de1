"""In-process evaluation of the camera-only pipeline on simulated drives (no processes, no bus).

For each speed and drive: a random scenario (tools/sim/scenario.py), and for each pothole and distractor only
the frames around it (every frame from when it is ``--from-m`` metres ahead of the rear axle until it is
``--to-m`` ahead), rendered by tools/sim/camera.py and cached as PNG under --cache. Features whose runs
overlap share one run. The pure pipeline (services/mono_pipeline) processes every ``--stride``-th frame (the
others are only kept as earlier frames, as the service does when it runs at fps / stride) with the true speed
and yaw rate; final observations go to the world with the true trajectory and are matched with
tools.sim.matcher. Prints a JSON report: per speed the matcher's figures plus depth error, Spearman rank
agreement between score and true depth (with a Fisher-z interval), and the camera-only recall of the targets
(>= 25 mm deep, >= 150 mm across).

    python -m tools.eval_mono --speeds 30,40,50 --potholes 100 --drives 4 [--stride 2] [--cache /tmp/mono-eval]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from scipy.stats import spearmanr

from edge.config import load_config, shipped_config_path
from services.mono_pipeline.observation import to_observation
from services.mono_pipeline.pipeline import MonoPipeline
from tools.sim import truth as sim_truth
from tools.sim.camera import CameraSim
from tools.sim.geo import Anchor
from tools.sim.matcher import match, summarise, wilson
from tools.sim.scenario import random_scenario
from tools.sim.surface import Surface
from tools.sim.vehicle import Trajectory

START_NS = 1_700_000_000_000_000_000


def frames_for(traj: Trajectory, s_m: float, from_m: float, to_m: float, fps: float, n_max: int) -> range:
    """Every frame from when the feature is from_m ahead of the rear axle until it is to_m ahead."""
    k0 = round(float(np.interp(s_m - from_m, traj.s, traj.t)) * fps)
    k1 = round(float(np.interp(s_m - to_m, traj.s, traj.t)) * fps)
    return range(max(0, k0), min(n_max, k1 + 1))


def spearman_ci(x: list[float], y: list[float]) -> tuple[float | None, list[float] | None]:
    if len(x) < 4:
        return None, None
    r = float(spearmanr(x, y).statistic)
    if not math.isfinite(r):
        return None, None
    z = math.atanh(max(-0.9999, min(0.9999, r)))
    h = 1.959964 / math.sqrt(len(x) - 3)
    return r, [math.tanh(z - h), math.tanh(z + h)]


def run_drive(
    mph: float,
    n: int,
    seed: int,
    span_m: tuple[float, float],
    stride: int,
    cache: Path,
    cfg_path: Path | None,
    camera_every: int = 1,
) -> dict[str, Any]:
    cfg = load_config(cfg_path or shipped_config_path())
    cam_cfg = cfg.camera[cfg.mono.camera]
    sc = random_scenario(n, seed, mph)
    surf = Surface(sc)
    traj = Trajectory(surf, sc.vehicle, sc.seed)
    sim = CameraSim(surf, traj, cam_cfg, sc.seed)
    anchor = Anchor(sc.origin_lat_deg, sc.origin_lon_deg)
    tr = sim_truth.build(surf)
    fps = cam_cfg.fps
    pipe0 = MonoPipeline(cfg.mono, cam_cfg)
    feats = sorted([p.s_m for p in sc.potholes] + [d.s_m for d in sc.distractors])
    groups: list[list[float]] = []
    for s in feats:
        if groups and s - groups[-1][-1] < span_m[0] - span_m[1] + 1.0:  # overlapping runs: one run
            groups[-1].append(s)
        else:
            groups.append([s])
    folder = cache / sc.name
    folder.mkdir(parents=True, exist_ok=True)
    found: list[dict[str, Any]] = []
    rendered = 0
    t_render = 0.0
    t_pipe = 0.0
    n_proc = 0
    for g in groups:
        ks = sorted({k for s in g for k in frames_for(traj, s, span_m[0], span_m[1], fps, sim.n_frames())})
        ks = [k for k in ks if k % camera_every == 0]  # a camera at fps / camera_every: the others never exist
        pipe = MonoPipeline(cfg.mono, cam_cfg, pipe0.source)
        finals = []
        for i, k in enumerate(ks):
            fn = folder / f"{k:06d}.png"
            img = cv2.imread(str(fn)) if fn.exists() else None
            if img is None:
                t0 = time.perf_counter()
                img = sim.render(k)
                t_render += time.perf_counter() - t0
                cv2.imwrite(str(fn), img)
                rendered += 1
            t = k / fps
            pose = traj.pose(t)
            stamp = START_NS + round(t * 1e9)
            pipe.push_speed(stamp, float(pose.speed[0]), float(pose.yaw_rate[0]))
            if i % stride:  # the service at fps / stride: the frames between are earlier frames only
                pipe.remember(img, stamp)
                continue
            t0 = time.perf_counter()
            res = pipe.process(img, stamp)
            t_pipe += time.perf_counter() - t0
            n_proc += 1
            finals += [tk for tk, st in res.published if st == "final"]
        finals += [tk for tk, _ in pipe.flush()]
        for tk in finals:
            ob = to_observation(tk, "final", seq=0, source="eval", clock="host", recv_mono_ns=0, method="eval")
            t = (ob.stamp_ns - START_NS) / 1e9
            pose = traj.pose(t)
            c, s_ = math.cos(pose.yaw[0]), math.sin(pose.yaw[0])
            px, py = ob.position_m[0], ob.position_m[1]
            ol = ob.outline_m.to_numpy().astype(np.float64)
            ex = pose.x[0] + c * np.append(ol[:, 0], px) - s_ * np.append(ol[:, 1], py)
            ny = pose.y[0] + s_ * np.append(ol[:, 0], px) + c * np.append(ol[:, 1], py)
            lat, lon = anchor.to_latlon(ex, ny)
            found.append(
                {
                    "lat": float(lat[-1]),
                    "lon": float(lon[-1]),
                    "depth_max_m": ob.depth_max_m,
                    "area_m2": ob.area_m2,
                    "volume_m3": ob.volume_m3,
                    "severity_fhwa": ob.severity_fhwa,
                    "outline": [[float(a), float(b)] for a, b in zip(lat[:-1], lon[:-1], strict=True)]
                    if ol.shape[0] >= 3
                    else None,
                    "score": ob.score,
                }
            )
    found = [f if f["outline"] is not None else {k: v for k, v in f.items() if k != "outline"} for f in found]
    matched = match(tr, found)
    return {
        "truth": tr,
        "found": found,
        "result": matched,
        "rendered": rendered,
        "render_s": t_render,
        "pipeline_s": t_pipe,
        "frames": n_proc,
        "anchor": anchor,
    }


def score_pairs(drive: dict[str, Any]) -> list[tuple[float, float]]:
    """(true depth, score) of every matched pothole: the nearest found pothole to each matched truth."""
    anchor: Anchor = drive["anchor"]
    pots = {p["id"]: p for p in drive["truth"]["potholes"]}
    f_xy = [np.array(anchor.to_enu(f["lat"], f["lon"])) for f in drive["found"]]
    out = []
    for pair in drive["result"].pairs:
        p = pots[pair.truth_id]
        txy = np.array(anchor.to_enu(p["lat"], p["lon"]))
        i = int(np.argmin([np.hypot(*(xy - txy)) for xy in f_xy]))
        sc = drive["found"][i].get("score")
        if sc is not None:
            out.append((float(p["depth_max_m"]), float(sc)))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.eval_mono", description=__doc__.splitlines()[0])
    ap.add_argument("--speeds", default="30,40,50")
    ap.add_argument("--potholes", type=int, default=100, help="potholes per speed (split over --drives)")
    ap.add_argument("--drives", type=int, default=4)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--from-m", type=float, default=13.0, help="frames from when a feature is this far ahead ...")
    ap.add_argument("--to-m", type=float, default=3.5, help="... until it is this far ahead of the rear axle")
    ap.add_argument("--stride", type=int, default=2, help="process every n-th frame (2: 15 FPS of a 30 FPS camera)")
    ap.add_argument(
        "--camera-every", type=int, default=1, help="the camera delivers every n-th frame only (6: a 5 FPS camera)"
    )
    ap.add_argument("--cache", default="/tmp/mono-eval")
    ap.add_argument("--config", default=None)
    args = ap.parse_args(argv)
    speeds = [float(x) for x in args.speeds.split(",")]
    per_drive = max(1, math.ceil(args.potholes / args.drives))
    report: dict[str, Any] = {
        "speeds_mph": speeds,
        "potholes_per_speed": per_drive * args.drives,
        "span_m": [args.from_m, args.to_m],
        "stride": args.stride,
        "camera_every": args.camera_every,
        "per_speed": {},
    }
    for mph in speeds:
        drives = [
            run_drive(
                mph,
                per_drive,
                args.seed + 1000 * d,
                (args.from_m, args.to_m),
                args.stride,
                Path(args.cache),
                Path(args.config) if args.config else None,
                args.camera_every,
            )
            for d in range(args.drives)
        ]
        fig = summarise([d["result"] for d in drives])
        sp = [x for d in drives for x in score_pairs(d)]
        rho, rho_ci = spearman_ci([a for a, _ in sp], [b for _, b in sp])
        errs = [abs(p.depth_err_m) * 1000 for d in drives for p in d["result"].pairs if p.depth_err_m is not None]
        target_ids = {
            (i, p["id"])
            for i, d in enumerate(drives)
            for p in d["truth"]["potholes"]
            if p["depth_max_m"] >= 0.025 and p["width_m"] >= 0.15
        }
        target_hit = sum(1 for i, d in enumerate(drives) for p in d["result"].pairs if (i, p.truth_id) in target_ids)
        fig.update(
            {
                "spearman_score_vs_depth": rho,
                "spearman_ci": rho_ci,
                "depth_err_mm_median": float(np.median(errs)) if errs else None,
                "target_truth": len(target_ids),
                "target_matched": target_hit,
                "target_recall": target_hit / len(target_ids) if target_ids else None,
                "target_recall_ci": wilson(target_hit, len(target_ids)),
                "frames_rendered": sum(d["rendered"] for d in drives),
                "render_s": sum(d["render_s"] for d in drives),
                "frames_processed": sum(d["frames"] for d in drives),
                "pipeline_ms_per_frame": 1000
                * sum(d["pipeline_s"] for d in drives)
                / max(1, sum(d["frames"] for d in drives)),
            }
        )
        report["per_speed"][f"{mph:g}"] = fig
        print(
            f"{mph:g} mph: recall {fig['recall']} precision {fig['precision']} depth err {fig['depth_err_mm_mean']} "
            f"spearman {rho}",
            file=sys.stderr,
            flush=True,
        )
    print(json.dumps(report, indent=1, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
