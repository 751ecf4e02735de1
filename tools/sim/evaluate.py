"""`pothole eval --drives N --speeds ...`: render random drives, run the whole system on each through
`sim play`, match what each pipeline found against the truth, aggregate per pipeline.

Drives are rendered once and cached by their inputs (tools/sim/drive_cache.py). One play per drive yields
all three pipelines (tools/sim/system_run.py): `fusion` and `mono` (each pipeline's observations through the
tracker engine alone) and `both` (the real tracker's queue). A pipeline whose service is not in this checkout,
or is disabled in the config, reports null.

Beside the contract's keys (docs/sim.md) the result holds `by_speed` ({speed: {pipeline: figures}}), `by_size`
({pipeline: {size class: figures of that class's potholes}}), `potholes` (one row per true pothole per pipeline
and drive: truth, what was found for it, signed errors; the plots' input, tools/sim/plots.py) and `commit`;
each drive its `realtime` (every process's final counters, tools/sim/realtime.py) and the result a
`realtime_summary` over all drives (with `--cpus N` the vehicle ran on N CPUs, tools/sim/cpu_limit.py).
"""

from __future__ import annotations

import argparse
import logging
import time
from pathlib import Path
from typing import Any

import numpy as np

from edge.config import load_config
from tools.measured import git_commit
from tools.sim import matcher, truth
from tools.sim.cpu_limit import available_cpus
from tools.sim.drive_cache import cache_root, rendered_drive
from tools.sim.placed import TruePose, placed_by_truth
from tools.sim.realtime import drive_summary
from tools.sim.realtime import summarise as realtime_summary
from tools.sim.scenario import random_scenario
from tools.sim.system_run import module_exists, run_system
from tools.sim.truth import SIZE_CLASSES

log = logging.getLogger("tools.eval")

ALL_PIPELINES = ("fusion", "mono", "both")


def sensors_for(pipelines: list[str], detector_enabled: bool) -> tuple[str, ...]:
    """The camera is rendered only when something will look at it (it is the costly sensor): the mono pipeline,
    or the detector feeding fusion's boxes."""
    mono = ("mono" in pipelines or "both" in pipelines) and module_exists("services.mono")
    boxes = detector_enabled and module_exists("services.detector")
    return ("truth", "gnss", "can", "lidar") + (("camera",) if mono or boxes else ())


def _signed_pct(found: Any, true: float) -> float | None:
    if not isinstance(found, int | float) or true <= 0:
        return None
    return (float(found) - true) / true * 100.0


def pothole_rows(
    tr: dict[str, Any], found: list[dict[str, Any]], res: matcher.MatchResult, **context: Any
) -> list[dict[str, Any]]:
    """One row per true pothole: its truth, what was found for it (None when missed), signed errors
    (found - true; % of the truth). ``context`` (speed_mph, seed, pipeline, ...) is copied into every row."""
    pairs = {p.truth_id: p for p in res.pairs}
    rows: list[dict[str, Any]] = []
    for t in tr["potholes"]:
        pair = pairs.get(str(t["id"]))
        f = found[pair.found_index] if pair is not None and pair.found_index is not None else {}
        depth = f.get("depth_max_m")
        row: dict[str, Any] = {
            **context,
            "truth_id": str(t["id"]),
            "size_class": t.get("size_class"),
            "diameter_m": t.get("diameter_m"),
            "water_filled": bool(t.get("water_filled", False)),
            "depth_true_m": t["depth_max_m"],
            "area_true_m2": t["area_m2"],
            "volume_true_m3": t["volume_m3"],
            "severity_true": t.get("severity_fhwa"),
            "matched": pair is not None,
            "depth_found_m": depth if isinstance(depth, int | float) else None,
            "area_found_m2": f.get("area_m2"),
            "volume_found_m3": f.get("volume_m3"),
            "severity_found": f.get("severity_fhwa"),
            "score_found": f.get("score"),
            "depth_err_mm": (float(depth) - t["depth_max_m"]) * 1000 if isinstance(depth, int | float) else None,
            "depth_err_pct": _signed_pct(depth, t["depth_max_m"]),
            "area_err_pct": _signed_pct(f.get("area_m2"), t["area_m2"]),
            "volume_err_pct": _signed_pct(f.get("volume_m3"), t["volume_m3"]),
            "position_err_m": pair.position_err_m if pair is not None else None,
            "iou": pair.iou if pair is not None else None,
            "shape_iou": pair.shape_iou if pair is not None else None,
        }
        rows.append(row)
    return rows


def _mean_abs(rows: list[dict[str, Any]], key: str) -> float | None:
    v = [abs(r[key]) for r in rows if r.get(key) is not None]
    return sum(v) / len(v) if v else None


def _ranks(v: np.ndarray) -> np.ndarray:
    """Ranks 1..n, ties sharing their mean rank."""
    order = np.argsort(v, kind="stable")
    r = np.empty(len(v))
    r[order] = np.arange(1, len(v) + 1)
    for x in np.unique(v):
        tie = v == x
        if np.count_nonzero(tie) > 1:
            r[tie] = r[tie].mean()
    return r


def spearman(a: list[float], b: list[float]) -> float | None:
    """Spearman's rank correlation (ties at mean ranks); None with fewer than 3 pairs or a constant side."""
    if len(a) < 3 or len(a) != len(b):
        return None
    ra, rb = _ranks(np.asarray(a, float)), _ranks(np.asarray(b, float))
    if ra.std() == 0 or rb.std() == 0:
        return None
    return float(np.corrcoef(ra, rb)[0, 1])


def score_rank_agreement(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Rank agreement between the severity score the pipeline gave a matched pothole and its true depth (the
    camera-only method rates by score; its order is what an agency triages by)."""
    hit = [r for r in rows if r["matched"] and isinstance(r.get("score_found"), int | float)]
    score = [float(r["score_found"]) for r in hit]
    depth = [float(r["depth_true_m"]) for r in hit]
    return {
        "score_depth_spearman": spearman(score, depth),
        "score_depth_spearman_ci": spearman_ci(score, depth),
        "scored": len(hit),
    }


def spearman_ci(
    a: list[float], b: list[float], resamples: int = 1000, seed: int = 0, level: float = 0.95
) -> list[float] | None:
    """Percentile bootstrap interval of Spearman's rho over the pairs (None with fewer than 5 pairs)."""
    if len(a) < 5:
        return None
    rng = np.random.default_rng(seed)
    av, bv = np.asarray(a, float), np.asarray(b, float)
    got = []
    for _ in range(resamples):
        idx = rng.integers(0, len(av), len(av))
        r = spearman(list(av[idx]), list(bv[idx]))
        if r is not None and np.isfinite(r):
            got.append(r)
    if len(got) < resamples // 2:
        return None
    lo, hi = np.percentile(got, [50 * (1 - level), 50 * (1 + level)])
    return [float(lo), float(hi)]


DEPTH_GOAL_MM = 5.0  # the brief: depth error <= 5 mm or 10 %
DEPTH_GOAL_PCT = 10.0


def _within_depth_goal(r: dict[str, Any]) -> bool:
    mm, pct = r.get("depth_err_mm"), r.get("depth_err_pct")
    return (mm is not None and abs(mm) <= DEPTH_GOAL_MM) or (pct is not None and abs(pct) <= DEPTH_GOAL_PCT)


def rows_summary(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Counts, recall with its Wilson interval, the matched potholes' mean absolute errors, the share of their
    depths within the brief's goal and their FHWA agreement (with its interval), over per-pothole rows."""
    hit = [r for r in rows if r["matched"]]
    sev = [r["severity_found"] == r["severity_true"] for r in hit if r["severity_found"] is not None]
    within = [_within_depth_goal(r) for r in hit if r.get("depth_err_mm") is not None]
    return {
        "truth": len(rows),
        "matched": len(hit),
        "recall": len(hit) / len(rows) if rows else None,
        "recall_ci": matcher.wilson(len(hit), len(rows)),
        "depth_err_mm_mean": _mean_abs(hit, "depth_err_mm"),
        "depth_err_pct_mean": _mean_abs(hit, "depth_err_pct"),
        "depth_within_goal": sum(within) / len(within) if within else None,
        "area_err_pct_mean": _mean_abs(hit, "area_err_pct"),
        "volume_err_pct_mean": _mean_abs(hit, "volume_err_pct"),
        "severity_fhwa_agreement": sum(sev) / len(sev) if sev else None,
        "severity_fhwa_agreement_ci": matcher.wilson(sum(sev), len(sev)),
    }


def size_table(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Per size class (small < 0.3 m <= medium < 0.75 m <= large): :func:`rows_summary` of its potholes."""
    return {name: rows_summary([r for r in rows if r["size_class"] == name]) for _, _, name in SIZE_CLASSES}


def goal_class_table(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """The brief's goal class (truth.in_goal_class), all of it, dry and water-filled (a LiDAR sees the water's
    surface, a camera its reflection: the depth under water is not measured): :func:`rows_summary` of each."""
    goal = [
        r for r in rows if r.get("diameter_m") is not None and truth.in_goal_class(r["diameter_m"], r["depth_true_m"])
    ]
    return {
        "goal class": rows_summary(goal),
        "dry": rows_summary([r for r in goal if not r["water_filled"]]),
        "water-filled": rows_summary([r for r in goal if r["water_filled"]]),
    }


def evaluate(args: argparse.Namespace, speeds: list[float], cpus: frozenset[int] | None = None) -> dict[str, Any]:
    """Every drive of ``args`` through the whole system; ``cpus``: the vehicle's CPUs (None: not confined)."""
    cfg = load_config(args.config)
    hog = bool(getattr(args, "hog", False))
    pipelines = list(ALL_PIPELINES) if args.pipeline in (None, "all") else [args.pipeline]
    sensors = sensors_for(pipelines, cfg.detector.enabled)
    work = Path(args.work) if args.work else cache_root().parent / "eval"
    results: dict[str, list[matcher.MatchResult]] = {p: [] for p in pipelines}
    ran: dict[str, bool] = dict.fromkeys(pipelines, False)
    drives: list[dict[str, Any]] = []
    by_speed: dict[str, dict[str, list[matcher.MatchResult]]] = {}
    placed: dict[str, list[matcher.MatchResult]] = {}  # each pipeline's own finals placed by the true pose
    rows: list[dict[str, Any]] = []
    for speed in speeds:
        for i in range(args.drives):
            seed = args.seed * 1000 + i
            t0 = time.monotonic()
            sc = random_scenario(args.potholes, seed, speed)
            drive, cached = rendered_drive(sc, cfg, sensors, root=work / "drives")
            render_s = time.monotonic() - t0
            run = run_system(drive, work / "runs" / drive.name, args.config, rate=args.rate, cpus=cpus, hog=hog)
            tr = truth.read(drive / "truth.json")
            entry: dict[str, Any] = {
                "speed_mph": speed,
                "seed": seed,
                "folder": str(drive),
                "cached": cached,
                "render_s": round(render_s, 2),
                **run.info,
            }
            for p in pipelines:
                found = run.found.get(p)
                if found is None:
                    continue
                ran[p] = True
                res = matcher.match(tr, found)
                results[p].append(res)
                by_speed.setdefault(f"{speed:g}", {}).setdefault(p, []).append(res)
                rows += pothole_rows(tr, found, res, pipeline=p, speed_mph=speed, seed=seed, drive=drive.name)
                entry[f"{p}_found"] = len(found)
            if isinstance(run.info.get("wall_start_s"), int | float):
                pose = TruePose.of(sc)
                for p in pipelines:
                    if p != "both" and run.found.get(p) is not None:
                        items = placed_by_truth(sc, run.messages, p, float(run.info["wall_start_s"]), pose)
                        placed.setdefault(p, []).append(matcher.match(tr, items))
            drives.append(entry)
            rt = drive_summary(run.info.get("realtime") or {})
            log.info(
                "drive %s at %g mph: render %.1f s (cached %s), play %.1f s, sweeps dropped %s of %s, "
                "mono frames processed %s of %s, lag max %s s",
                drive.name,
                speed,
                render_s,
                cached,
                run.info.get("play_s", 0.0),
                rt["sweeps_dropped"],
                rt["sweeps_published"],
                rt["frames_processed"],
                rt["frames_received"],
                rt["lag_max_s"],
            )
    figures = {p: (matcher.summarise(results[p]) if ran[p] else None) for p in pipelines}
    for p, fig in figures.items():
        if fig is not None:
            fig.update(score_rank_agreement([r for r in rows if r["pipeline"] == p]))
    speed_figures = {s: {p: matcher.summarise(r) for p, r in d.items()} for s, d in by_speed.items()}
    for s, d in speed_figures.items():
        for p, fig in d.items():
            fig.update(score_rank_agreement([r for r in rows if r["pipeline"] == p and f"{r['speed_mph']:g}" == s]))
    return {
        "speeds_mph": speeds,
        "drives_per_speed": args.drives,
        "rendered": list(sensors),
        "placed_by_truth": {p: matcher.summarise(r) for p, r in placed.items()},
        "detector": bool(cfg.detector.enabled),  # fusion with detector boxes, mono on them (else motion-depth ROIs)
        "pipelines": figures,
        "by_speed": speed_figures,
        "by_size": {p: size_table([r for r in rows if r["pipeline"] == p]) for p in pipelines if ran[p]},
        "by_goal_class": {p: goal_class_table([r for r in rows if r["pipeline"] == p]) for p in pipelines if ran[p]},
        "potholes": rows,
        "potholes_per_drive": args.potholes,
        "seed": args.seed,
        "rate": args.rate,
        "commit": git_commit(),
        "drives": drives,
        "realtime_summary": realtime_summary(
            [d.get("realtime") or {} for d in drives],
            cpus=len(cpus) if cpus is not None else len(available_cpus()),
            confined=cpus is not None,
            hog=hog,
        ),
    }
