"""In-process evaluation of the fusion pipeline: simulated sweeps -> the pure pipeline -> final observations ->
world positions through the TRUE trajectory -> found list -> tools.sim.matcher, pooled per speed.

`python -m tools.eval_fusion --drives 9 --speeds 30,40,50 --potholes 12 --length-m 200 [--json] [--workers 2]`

It measures the pipeline alone (no processes, no GNSS placement error, no tracker): recall, precision
(distractors count as false positives), depth/area/volume error and FHWA agreement with Wilson intervals, for
all potholes and for the goal class (>= 300 mm across and >= 25 mm deep). Options model the robustness cases:
``--drop-packets F`` removes a fraction of each sweep's packets, ``--speed-dropout A:B`` silences CAN between
drive seconds A and B (GNSS speed/course fallback).
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from collections.abc import Iterator
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from edge.config import load_config
from edge.messages import GnssFix, LidarScan, Observation, VehicleSpeed
from services.fusion_pipeline.pipeline import FusionPipeline
from tools.fusion_sim import SimDrive, SimStep
from tools.sim import matcher, truth
from tools.sim.placed import placed_by_truth
from tools.sim.scenario import random_scenario

ROOT = Path(__file__).resolve().parents[1]
SIM_VEHICLE = ROOT / "edge" / "data" / "sim-vehicle.toml"
log = logging.getLogger("tools.eval_fusion")


def cached_steps(drive: SimDrive, cache: str | None) -> Iterator[SimStep]:
    """The drive's steps, rendered once and kept in ``cache`` (a folder; msgpack of the messages) when given,
    keyed by the scenario and the simulator code, so iterations on the pipeline skip the rendering."""
    if not cache:
        yield from drive.steps()
        return
    import hashlib

    import msgspec

    from edge.config import to_toml

    code = b"".join(p.read_bytes() for p in sorted((ROOT / "tools" / "sim").glob("*.py")))
    code += (ROOT / "tools" / "fusion_sim.py").read_bytes()
    key = hashlib.sha256(repr(drive.scenario).encode() + to_toml(drive.cfg).encode() + code).hexdigest()[:16]
    path = Path(cache) / f"{drive.scenario.name}-{key}.msgpack"
    fmt = list[tuple[LidarScan, list[VehicleSpeed], list[GnssFix], float]]
    if path.exists():
        for scan, speeds, fixes, t in msgspec.msgpack.decode(path.read_bytes(), type=fmt):
            yield SimStep(scan, speeds, fixes, t)
        return
    steps = list(drive.steps())
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    tmp.write_bytes(msgspec.msgpack.encode([(s.scan, s.speeds, s.fixes, s.t_s) for s in steps]))
    tmp.replace(path)
    yield from steps


def run_drive(
    seed: int,
    speed: float,
    potholes: int,
    length_m: float | None,
    config: str | None = None,
    drop_packets: float = 0.0,
    speed_dropout: tuple[float, float] | None = None,
    cache: str | None = None,
) -> dict[str, Any]:
    """One drive through the pipeline; returns the truth, the found list and timings."""
    cfg = load_config(config or str(SIM_VEHICLE))
    sc = random_scenario(potholes, seed, speed, length_m=length_m)
    drive = SimDrive(sc, cfg)
    pipe = FusionPipeline.from_config(cfg)
    rng = np.random.default_rng([seed, 77])
    finals: list[Observation] = []
    provisional = 0
    times: list[float] = []
    t0 = time.perf_counter()
    for step in cached_steps(drive, cache):
        for s in step.speeds:
            t = (s.stamp_ns - drive.start_ns) / 1e9
            if speed_dropout is not None and speed_dropout[0] <= t < speed_dropout[1]:
                continue
            pipe.on_speed(s)
        for f in step.fixes:
            pipe.on_fix(f)
        scan = step.scan
        if drop_packets > 0:
            scan = drop_scan_packets(scan, drop_packets, rng)
        ts = time.perf_counter()
        obs = pipe.on_scan(scan)
        times.append(time.perf_counter() - ts)
        provisional += sum(1 for o in obs if o.status != "final")
        finals += [o for o in obs if o.status == "final"]
    wall = time.perf_counter() - t0
    found = placed_by_truth(sc, finals, "fusion", drive.start_ns / 1e9, drive.pose)
    tr = truth.build(drive.surface)
    return {
        "seed": seed,
        "speed_mph": speed,
        "truth": tr,
        "found": found,
        "provisional": provisional,
        "sweep_s": times,
        "wall_s": wall,
        "counters": pipe.counters.__dict__,
    }


def drop_scan_packets(scan: Any, fraction: float, rng: np.random.Generator) -> Any:
    """The scan with runs of points removed as whole packets would be (by azimuth blocks of ~0.6 deg)."""
    import msgspec

    from edge.messages import Array

    xyz = scan.xyz.to_numpy()
    az = np.degrees(np.arctan2(xyz[:, 1], xyz[:, 0])) % 360.0
    blk = (az / 4.8).astype(np.int64)  # one VLP-32C packet spans ~4.8 degrees at 10 Hz
    lost = rng.random(blk.max() + 1 if blk.size else 1) < fraction
    keep = ~lost[blk]
    return msgspec.structs.replace(
        scan,
        xyz=Array.from_numpy(xyz[keep]),
        t_offset_s=Array.from_numpy(scan.t_offset_s.to_numpy()[keep]),
        ring=Array.from_numpy(scan.ring.to_numpy()[keep]),
        intensity=Array.from_numpy(scan.intensity.to_numpy()[keep]),
        return_type=Array.from_numpy(scan.return_type.to_numpy()[keep]),
        gaps=int(lost.sum()),
    )


def goal_subset(tr: dict[str, Any]) -> dict[str, Any]:
    sub = dict(tr)
    sub["potholes"] = [p for p in tr["potholes"] if truth.in_goal_class(p["diameter_m"], p["depth_max_m"])]
    return sub


def figures(results: list[dict[str, Any]]) -> dict[str, Any]:
    """Pooled figures: all potholes, and recall on the goal class (precision counts every found pothole)."""
    allm = [matcher.match(r["truth"], r["found"]) for r in results]
    out: dict[str, Any] = {"all": matcher.summarise(allm)}
    gm = []
    for r in results:
        sub = goal_subset(r["truth"])
        res = matcher.match(sub, r["found"])
        gm.append(res)
    g = matcher.summarise(gm)
    # in the goal subset a found small pothole is "unmatched" only because its truth was left out: precision of
    # the goal class is judged on the full truth (above), recall and errors here
    keys = (
        "recall",
        "recall_ci",
        "matched",
        "truth",
        "depth_err_mm_mean",
        "depth_err_pct_mean",
        "area_err_pct_mean",
        "volume_err_pct_mean",
        "severity_fhwa_agreement",
        "position_err_m_mean",
        "iou_mean",
    )
    out["goal"] = {k: g[k] for k in keys if k in g}
    sweep = np.concatenate([np.asarray(r["sweep_s"]) for r in results]) if results else np.zeros(0)
    out["sweep_ms_median"] = round(float(np.median(sweep)) * 1e3, 2) if sweep.size else None
    out["sweep_ms_p95"] = round(float(np.percentile(sweep, 95)) * 1e3, 2) if sweep.size else None
    return out


def _job(a: tuple[Any, ...]) -> dict[str, Any]:
    return run_drive(*a)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.eval_fusion", description=__doc__.splitlines()[0])
    ap.add_argument("--drives", type=int, default=3)
    ap.add_argument("--speeds", default="30,40,50")
    ap.add_argument("--potholes", type=int, default=12)
    ap.add_argument("--length-m", type=float, default=None)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--config", default=None)
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--drop-packets", type=float, default=0.0)
    ap.add_argument("--speed-dropout", default=None, help="A:B drive seconds without CAN speed")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--cache", default=None, help="keep the rendered sweeps in this folder (iterations)")
    ap.add_argument("--dump", default=None, help="write per-drive truth and found lists into this folder")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, stream=sys.stderr, format="%(asctime)s %(name)s %(message)s")
    speeds = [float(s) for s in args.speeds.split(",") if s]
    dropout = tuple(float(v) for v in args.speed_dropout.split(":")) if args.speed_dropout else None
    jobs = [
        (args.seed * 1000 + i, sp, args.potholes, args.length_m, args.config, args.drop_packets, dropout, args.cache)
        for sp in speeds
        for i in range(args.drives)
    ]
    if args.workers > 1:
        with ProcessPoolExecutor(args.workers) as ex:
            results = list(ex.map(_job, jobs))
    else:
        results = [_job(j) for j in jobs]
    if args.dump:
        d = Path(args.dump)
        d.mkdir(parents=True, exist_ok=True)
        for r in results:
            stem = f"s{r['seed']}-v{r['speed_mph']:g}"
            (d / f"{stem}-truth.json").write_text(json.dumps(r["truth"]))
            (d / f"{stem}-found.json").write_text(json.dumps(r["found"]))
    table = {f"{sp:g}": figures([r for r in results if r["speed_mph"] == sp]) for sp in speeds}
    table["pooled"] = figures(results)
    if args.json:
        print(json.dumps(table, indent=1))
    else:
        print(render_table(table))
    return 0


def _pct(v: Any) -> str:
    return "-" if v is None else f"{100 * v:.1f}"


def _ci(v: Any) -> str:
    return "-" if not v else f"[{100 * v[0]:.0f}, {100 * v[1]:.0f}]"


def _num(v: Any, f: str = ".1f") -> str:
    return "-" if v is None else format(v, f)


def render_table(table: dict[str, Any]) -> str:
    head = (
        "speed",
        "truth",
        "found",
        "recall % [CI]",
        "precision % [CI]",
        "FP",
        "dup",
        "goal recall % [CI]",
        "depth err mm / %",
        "area err %",
        "vol err %",
        "FHWA agree %",
        "sweep ms med/p95",
    )
    rows = [" | ".join(head), " | ".join("---" for _ in head)]
    for sp, f in table.items():
        a, g = f["all"], f["goal"]
        rows.append(
            " | ".join(
                [
                    sp,
                    str(a["truth"]),
                    str(a["found"]),
                    f"{_pct(a['recall'])} {_ci(a['recall_ci'])}",
                    f"{_pct(a['precision'])} {_ci(a['precision_ci'])}",
                    str(a["false_positives"]),
                    str(a["duplicates"]),
                    f"{_pct(g.get('recall'))} {_ci(g.get('recall_ci'))} (n={g.get('truth')})",
                    f"{_num(g.get('depth_err_mm_mean'))} / {_num(g.get('depth_err_pct_mean'))}",
                    _num(g.get("area_err_pct_mean")),
                    _num(g.get("volume_err_pct_mean")),
                    _pct(g.get("severity_fhwa_agreement")),
                    f"{_num(f['sweep_ms_median'])} / {_num(f['sweep_ms_p95'])}",
                ]
            )
        )
    return "\n".join(rows)


if __name__ == "__main__":
    raise SystemExit(main())
