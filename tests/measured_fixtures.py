"""Small eval and bench results built by the real code paths (matcher, evaluate's rows and size table),
for the tests of tools/measured.py and tools/sim/plots.py. Nothing here is a hand-typed figure of the system."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from edge.messages import Health, RealTime
from tools.sim import matcher
from tools.sim.evaluate import goal_class_table, pothole_rows, size_table
from tools.sim.geo import Anchor
from tools.sim.realtime import drive_realtime, drive_summary, summarise
from tools.sim.truth import size_class

ORIGIN = (39.1361, -84.5186)


def _ellipse(anchor: Anchor, e: float, n: float, a: float, b: float, k: int = 24) -> list[list[float]]:
    t = np.linspace(0, 2 * np.pi, k, endpoint=False)
    lat, lon = anchor.to_latlon(e + a * np.cos(t), n + b * np.sin(t))
    return [[float(x), float(y)] for x, y in zip(lat, lon, strict=True)]


def truth_and_found(scale: float) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """A truth of three potholes (small, medium, large) and a found list that matches the medium and large ones
    with errors growing with ``scale``, misses the small one and adds one false positive far away."""
    anchor = Anchor(*ORIGIN)
    pots: list[dict[str, Any]] = []
    for i, (e, d, depth) in enumerate(((10.0, 0.2, 0.02), (30.0, 0.5, 0.04), (50.0, 1.0, 0.08))):
        lat, lon = anchor.to_latlon(e, 0.0)
        area = math.pi * (d / 2) ** 2
        pots.append(
            {
                "id": f"p{i + 1:03d}",
                "lat": float(lat),
                "lon": float(lon),
                "outline": _ellipse(anchor, e, 0.0, d / 2, d / 2),
                "depth_max_m": depth,
                "area_m2": area,
                "volume_m3": area * depth / 2,
                "severity_fhwa": "low" if depth < 0.025 else "moderate" if depth <= 0.05 else "high",
                "size_class": size_class(d),
                "diameter_m": d,
                "water_filled": False,
            }
        )
    truth = {"origin": {"lat_deg": ORIGIN[0], "lon_deg": ORIGIN[1]}, "potholes": pots, "distractors": []}
    found = []
    for p, e in ((pots[1], 30.0), (pots[2], 50.0)):
        lat, lon = anchor.to_latlon(e + 0.1 * scale, 0.0)
        found.append(
            {
                "lat": float(lat),
                "lon": float(lon),
                "depth_max_m": p["depth_max_m"] * (1 + 0.1 * scale),
                "area_m2": p["area_m2"] * (1 - 0.05 * scale),
                "volume_m3": p["volume_m3"] * (1 + 0.2 * scale),
                "severity_fhwa": p["severity_fhwa"],
                "outline": _ellipse(anchor, e + 0.1 * scale, 0.0, p["diameter_m"] / 2, p["diameter_m"] / 2),
            }
        )
    lat, lon = anchor.to_latlon(80.0, 0.0)
    found.append(
        {
            "lat": float(lat),
            "lon": float(lon),
            "depth_max_m": 0.03,
            "area_m2": 0.1,
            "volume_m3": 0.001,
            "severity_fhwa": "moderate",
        }
    )
    return truth, found


def eval_result(
    speeds: tuple[float, ...] = (30.0, 50.0), mono_ran: bool = False, one_cpu_hog: bool = False
) -> dict[str, Any]:
    """An eval --drives result of one drive per speed for `fusion` (and `mono` as null unless ``mono_ran``), on
    2 CPUs (with ``one_cpu_hog``: run with `--cpus 1 --hog`); drive k lost k sweeps."""
    pipelines = ["fusion", "mono"]
    results: dict[str, list[matcher.MatchResult]] = {p: [] for p in pipelines}
    by_speed: dict[str, dict[str, Any]] = {}
    rows: list[dict[str, Any]] = []
    for k, speed in enumerate(speeds):
        tr, found = truth_and_found(scale=1.0 + k)
        for p in pipelines if mono_ran else ["fusion"]:
            res = matcher.match(tr, found)
            results[p].append(res)
            by_speed.setdefault(f"{speed:g}", {})[p] = matcher.summarise([res])
            rows += pothole_rows(tr, found, res, pipeline=p, speed_mph=speed, seed=k, drive=f"d{k}")
    ran = {"fusion": True, "mono": mono_ran}
    realtimes = [drive_realtime_of(k, (100, 80 - k, 20 + k)) for k in range(len(speeds))]  # drive k lost k sweeps
    return {
        "speeds_mph": list(speeds),
        "drives_per_speed": 1,
        "potholes_per_drive": 3,
        "seed": 0,
        "rendered": ["truth", "gnss", "can", "lidar"],
        "pipelines": {p: matcher.summarise(results[p]) if ran[p] else None for p in pipelines},
        "by_speed": by_speed,
        "by_size": {p: size_table([r for r in rows if r["pipeline"] == p]) for p in pipelines if ran[p]},
        "by_goal_class": {p: goal_class_table([r for r in rows if r["pipeline"] == p]) for p in pipelines if ran[p]},
        "potholes": rows,
        "commit": None,
        "drives": [{"speed_mph": s, "seed": k, "realtime": realtimes[k]} for k, s in enumerate(speeds)],
        "realtime_summary": summarise(realtimes, cpus=1 if one_cpu_hog else 2, confined=one_cpu_hog, hog=one_cpu_hog),
    }


def _health(process: str, rt: RealTime | None) -> Health:
    return Health(
        stamp_ns=1,
        recv_mono_ns=1,
        seq=9,
        source=process,
        process=process,
        state="stopping",
        pid=1,
        uptime_s=9.0,
        realtime=rt,
    )


def drive_realtime_of(sweeps_lost: int, frames: tuple[int, int, int]) -> dict[str, Any]:
    """The `realtime` of one drive as tools/sim/realtime.py builds it from each process's final Health: the
    Velodyne driver published 90 sweeps, fusion processed 90 - ``sweeps_lost`` of them (dropping as many), mono
    received, processed and shed ``frames``; the tracker reported no counters (null)."""
    received, processed, shed = frames
    last = {
        "driver-velodyne-roof": _health("driver-velodyne-roof", RealTime(unit="sweeps", published=90)),
        "service-fusion": _health(
            "service-fusion",
            RealTime(
                unit="sweeps",
                received=90,
                processed=90 - sweeps_lost,
                dropped=sweeps_lost,
                lag_s=0.1,
                lag_max_s=0.4 + sweeps_lost,
            ),
        ),
        "service-mono": _health(
            "service-mono",
            RealTime(unit="frames", received=received, processed=processed, shed=shed, lag_max_s=0.9),
        ),
        "service-tracker": _health("service-tracker", None),
    }
    return drive_realtime(last, last)


def _cpu_figures(processes: dict[str, float], realtime: dict[str, Any], vehicle_cpus: int) -> dict[str, Any]:
    total = sum(v for k, v in processes.items() if k.startswith(("driver-", "service-")))
    return {
        "processes": {
            k: {"drive_pct": v, "idle_pct": 0.5, "in_system": k.startswith(("driver-", "service-"))}
            for k, v in processes.items()
        },
        "system_drive_pct": total,
        "system_idle_pct": 1.5,
        "cores": 2,
        "system_drive_pct_of_all_cores": total / 2,
        "drive_s": 9.0,
        "idle_s": 6.0,
        "drive": {"speed_mph": 30.0, "length_m": 120.0, "potholes": 4, "seed": 1, "sensors": ["lidar"]},
        "vehicle_cpus": vehicle_cpus,
        "confined": vehicle_cpus == 1,
        "realtime": realtime,
        "realtime_summary": drive_summary(realtime),
    }


def bench_result() -> dict[str, Any]:
    """A bench --json result in the registry's format: four benchmarks, one failed, two the system CPU (on both
    CPUs, and confined to one, where fusion lost 3 sweeps and mono shed frames)."""
    from tools.bench.registry import BenchReport, constant, stats

    frame = BenchReport("mono.service_frame", "one frame", stats([0.030, 0.031, 0.050]), "budget", constant(0.0667))
    cpu = BenchReport(
        "system.cpu_drive",
        "whole system",
        stats([80.0, 90.0, 120.0]),
        "the same processes with no drive playing",
        stats([5.0, 6.0]),
        unit="%",
        figures={
            "processes": {
                "driver-velodyne-roof": {"drive_pct": 7.5, "idle_pct": 0.5, "in_system": True},
                "service-fusion": {"drive_pct": 60.25, "idle_pct": 1.0, "in_system": True},
                "sim-play": {"drive_pct": 4.0, "idle_pct": 2.0, "in_system": False},
            },
            "system_drive_pct": 67.75,
            "system_idle_pct": 1.5,
            "cores": 2,
            "system_drive_pct_of_all_cores": 33.875,
            "drive_s": 9.0,
            "idle_s": 6.0,
            "drive": {"speed_mph": 30.0, "length_m": 120.0, "potholes": 4, "seed": 1, "sensors": ["lidar"]},
            "vehicle_cpus": 2,
            "confined": False,
            "realtime": drive_realtime_of(0, (150, 140, 10)),
            "realtime_summary": drive_summary(drive_realtime_of(0, (150, 140, 10))),
        },
    )
    one = BenchReport(
        "system.cpu_drive_1cpu",
        "whole system on one CPU",
        stats([90.0, 95.0, 99.0]),
        "the same processes with no drive playing",
        stats([5.0, 6.0]),
        unit="%",
        figures=_cpu_figures(
            {"driver-velodyne-roof": 9.5, "service-fusion": 70.0, "sim-play": 4.5},
            drive_realtime_of(3, (150, 60, 90)),
            vehicle_cpus=1,
        ),
    )
    rows = [
        frame.as_dict(),
        cpu.as_dict(),
        one.as_dict(),
        {"name": "velodyne.broken", "error": "RuntimeError: no | socket"},
    ]
    rows[0]["wall_s"] = 1.0
    return {"benchmarks": rows, "wall_s": 10.0, "cores": 2, "commit": None}
