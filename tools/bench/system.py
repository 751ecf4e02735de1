"""The whole system's CPU on a simulated drive: every driver and service as its own process, on this machine.

A short random drive (rendered once, cached: tools/sim/drive_cache.py) is played through the whole system
(tools/sim/system_run.run_system) while :class:`tools.bench.system_cpu.CpuSampler` reads each child process's
CPU time from /proc. Baseline: the same processes, started the same way, with no drive playing (an idle
"drive" that sends one CAN frame at its end). Measured and baseline are the system's total CPU, % of one
core, in 1 s windows; figures hold the per-process table and the total against the machine's cores.

The simulator (``sim-play``, which also starts the camera driver: that driver's start-up falls inside the
window) and this process (``harness``: the bus recorder) are listed but are not part of the system's total.

``system.cpu_drive`` runs the system on every CPU of this machine; ``system.cpu_drive_1cpu`` the same drive
with every vehicle process confined to one CPU (`pothole eval --cpus 1`: the simulator on the others, this
process left as it is; it needs at least two CPUs). Both carry how each process kept up (``realtime``: its
final counters, tools/sim/realtime.py) and the drive's headline (``realtime_summary``: sweeps dropped, frames
processed, worst lag): the README's real-time table (tools/measured.py) is these two side by side.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Any

from tools.bench.registry import BenchReport, register, stats
from tools.bench.system_cpu import ROOT_LABEL, CpuSampler, Track, cpu_between, window_pct

SPEED_MPH = 30.0
LENGTH_M = 120.0  # about 9 s at 30 mph
POTHOLES = 4
SEED = 1301
IDLE_S = 6.0
SYSTEM_PREFIXES = ("driver-", "service-")


def _idle_drive(real: Path, folder: Path, seconds: float) -> Path:
    """A drive folder that plays nothing for ``seconds`` and then one real CAN frame (so play waits)."""
    folder.mkdir(parents=True, exist_ok=True)
    manifest = json.loads((real / "drive.json").read_text())
    start_s = int(manifest["start_ns"]) / 1e9
    first = (real / manifest["files"]["can"]).read_text().splitlines()[0].split()
    (folder / "can.log").write_text(f"({start_s + seconds:.6f}) {first[1]} {first[2]}\n")
    idle = {
        "duration_s": seconds,
        "start_ns": manifest["start_ns"],
        "files": {"can": "can.log"},
        "scenario": {"name": "idle"},
    }
    (folder / "drive.json").write_text(json.dumps(idle))
    return folder


def _play_window(sampler: CpuSampler, seconds: float) -> tuple[float, float]:
    """The last ``seconds`` before `sim play` exited (monotonic), where the drive played."""
    plays = sampler.by_label("sim-play")
    if not plays:
        raise RuntimeError("sim play was never seen running")
    end = max(t.last_seen for t in plays)
    return end - seconds, end


def _run(
    drive: Path, folder: Path, seconds: float, cpus: frozenset[int] | None
) -> tuple[dict[str, float], list[float], float, dict[str, Any]]:
    """Run the system on ``drive`` (its vehicle processes on ``cpus``; None: all): per-process % of one core
    over the play window, the system's 1 s windows (%), the window's length (s), every process's real-time
    counters."""
    from tools.sim.system_run import run_system

    with CpuSampler(interval_s=0.1, include_root=True) as sampler:
        res = run_system(drive, folder, None, rate=1.0, cpus=cpus)
    if res.info.get("play_rc") != 0:
        raise RuntimeError(f"sim play exited {res.info.get('play_rc')} on {drive}; logs in {folder / 'logs'}")
    t0, t1 = _play_window(sampler, seconds)
    per: dict[str, float] = {}
    for tr in sampler.tracks.values():
        per[tr.label] = per.get(tr.label, 0.0) + 100.0 * cpu_between(tr, t0, t1) / (t1 - t0)
    system: list[Track] = [t for t in sampler.tracks.values() if t.label.startswith(SYSTEM_PREFIXES)]
    return per, window_pct(system, t0, t1, 1.0), t1 - t0, res.info.get("realtime") or {}


@register("system.cpu_drive")
def bench_system_cpu() -> BenchReport:
    return _bench_drive("system.cpu_drive", None)


@register("system.cpu_drive_1cpu")
def bench_system_cpu_1cpu() -> BenchReport:
    return _bench_drive("system.cpu_drive_1cpu", 1)


def _bench_drive(name: str, n_cpus: int | None) -> BenchReport:
    from edge.config import load_config
    from tools.sim.cpu_limit import available_cpus, vehicle_cpus
    from tools.sim.drive_cache import cache_root, rendered_drive
    from tools.sim.evaluate import sensors_for
    from tools.sim.realtime import drive_summary
    from tools.sim.scenario import random_scenario

    cpus = vehicle_cpus(n_cpus)  # CpuLimitError on a machine with one CPU: reported as this benchmark's error
    cfg = load_config(None)
    sensors = sensors_for(["both"], cfg.detector.enabled)
    sc = random_scenario(POTHOLES, SEED, SPEED_MPH, length_m=LENGTH_M)
    drive, cached = rendered_drive(sc, cfg, sensors, root=cache_root().parent / "bench")
    duration = float(json.loads((drive / "drive.json").read_text())["duration_s"])
    with tempfile.TemporaryDirectory(prefix="pothole-bench-system-") as tmp:
        idle_drive = _idle_drive(drive, Path(tmp) / "idle-drive", IDLE_S)
        idle, idle_windows, idle_s, _ = _run(idle_drive, Path(tmp) / "idle", IDLE_S, cpus)
        busy, busy_windows, busy_s, realtime = _run(drive, Path(tmp) / "drive", duration, cpus)
    cores = os.cpu_count() or 1
    vehicle = len(cpus) if cpus is not None else len(available_cpus())
    rows: dict[str, Any] = {}
    for label in sorted(set(busy) | set(idle)):
        if not label.startswith(SYSTEM_PREFIXES) and busy.get(label, 0.0) == idle.get(label, 0.0) == 0.0:
            continue  # a helper that did nothing in either window (e.g. a finished render worker)
        rows[label] = {
            "drive_pct": round(busy.get(label, 0.0), 2),
            "idle_pct": round(idle.get(label, 0.0), 2),
            "in_system": label.startswith(SYSTEM_PREFIXES),
        }
    total = sum(v for k, v in busy.items() if k.startswith(SYSTEM_PREFIXES))
    total_idle = sum(v for k, v in idle.items() if k.startswith(SYSTEM_PREFIXES))
    figures: dict[str, Any] = {
        "processes": rows,
        "system_drive_pct": round(total, 2),
        "system_idle_pct": round(total_idle, 2),
        "cores": cores,
        "system_drive_pct_of_all_cores": round(total / cores, 2),
        "drive_s": round(busy_s, 2),
        "idle_s": round(idle_s, 2),
        "drive": {
            "speed_mph": SPEED_MPH,
            "length_m": LENGTH_M,
            "potholes": POTHOLES,
            "seed": SEED,
            "sensors": list(sensors),
            "cached": cached,
        },
        "not_in_system": ["sim-play (the simulator)", f"{ROOT_LABEL} (this process: the bus recorder)"],
        "vehicle_cpus": vehicle,
        "confined": cpus is not None,
        "realtime": realtime,
        "realtime_summary": drive_summary(realtime),
    }
    on = f"confined to {vehicle} CPU(s)" if cpus is not None else f"on all {vehicle} CPU(s)"
    return BenchReport(
        name=name,
        what=f"whole system ({on}) on a {LENGTH_M:g} m simulated drive at {SPEED_MPH:g} mph: CPU of every driver "
        f"and service, % of one core in 1 s windows ({cores} cores = {100 * cores} %)",
        measured=stats(busy_windows or [total]),
        baseline_name="the same processes with no drive playing",
        baseline=stats(idle_windows or [total_idle]),
        unit="%",
        figures=figures,
    )
