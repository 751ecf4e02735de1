"""Benchmark: how early the driver is warned, for new potholes (distance) and known ones (seconds).

A 250 m simulated drive with 8 potholes (LiDAR, GNSS, CAN; cached) is played once through the whole system;
what the tracker received is recorded. The recording is then replayed through the tracker engine twice on one
queue: the first pass is a first drive (new-pothole alerts, at the distance the sensors allowed), the second a
later drive past the same potholes, now in the queue (known-pothole alerts, announced before the sensors see
them). Baselines: the brief's 5 s goal for known potholes; for new ones the distance at which the first
observation of that pothole arrived (the earliest the tracker could have warned).
"""

from __future__ import annotations

import tempfile
from pathlib import Path

from edge.messages import Alert, GnssFix, Message, Observation
from tools.bench.registry import BenchReport, constant, register, stats

KNOWN_GOAL_S = 5.0
SPEED_MPH = 30.0
LENGTH_M = 250.0
POTHOLES = 8
SEED = 1401
SENSORS = ("truth", "gnss", "can", "lidar")


@register("tracker.alert_lead_time")
def bench_alert_lead_time() -> BenchReport:
    from edge.config import load_config
    from edge.queue import Queue
    from tools.sim.drive_cache import cache_root, rendered_drive
    from tools.sim.found import replay
    from tools.sim.scenario import random_scenario
    from tools.sim.system_run import run_system

    cfg = load_config(None)
    sc = random_scenario(POTHOLES, SEED, SPEED_MPH, length_m=LENGTH_M)
    drive, _ = rendered_drive(sc, cfg, SENSORS, root=cache_root().parent / "bench")
    with tempfile.TemporaryDirectory(prefix="pothole-bench-lead-") as tmp:
        run = run_system(drive, Path(tmp) / "run", None)
        from tools.sim import bus_record

        messages = list(bus_record.load(Path(tmp) / "run" / "bus.rec"))
        first: list[Alert] = []
        second: list[Alert] = []
        queue = Queue(str(Path(tmp) / "lead.sqlite"), targets=[])
        try:
            replay(cfg, messages, {"fusion", "mono"}, queue, first.append)
            replay(cfg, messages, {"fusion", "mono"}, queue, second.append)
        finally:
            queue.close()
    new = [a.distance_m for a in first if a.kind == "new"]
    known = [a.time_to_reach_s for a in second if a.kind == "known" and a.time_to_reach_s is not None]
    # a pothole closer to the start of the drive than the alert horizon can only be announced as early as
    # the drive (and the first fix) allows: report those apart
    horizon_m = cfg.tracker.alert_horizon_s * SPEED_MPH * 0.44704
    beyond = [
        a.time_to_reach_s
        for a in second
        if a.kind == "known"
        and a.time_to_reach_s is not None
        and a.uuid is not None
        and _start_distance(a, messages) > horizon_m
    ]
    first_seen = [max(o.position_m[0], 0.0) for o in messages if isinstance(o, Observation)]
    if not known:
        raise RuntimeError(f"no known-pothole alert on the second pass ({len(second)} alerts; run: {run.info})")
    return BenchReport(
        name="tracker.alert_lead_time",
        what=f"known-pothole alert lead time on a second pass ({SPEED_MPH:g} mph, {POTHOLES} potholes)",
        measured=stats(known),
        baseline_name=f"the brief's goal: {KNOWN_GOAL_S:g} s before the vehicle reaches it",
        baseline=constant(KNOWN_GOAL_S),
        unit="s ahead",
        figures={
            "new_alerts": len(new),
            "new_alert_distance_m_median": round(stats(new).median, 2) if new else None,
            "new_alert_distance_m_min": round(min(new), 2) if new else None,
            "observation_distance_m_max": round(max(first_seen), 2) if first_seen else None,
            "known_alerts": len(known),
            "known_lead_s_min": round(min(known), 2),
            "known_beyond_horizon_from_start": len(beyond),
            "known_beyond_horizon_lead_s_median": round(stats(beyond).median, 2) if beyond else None,
        },
    )


def _start_distance(alert: Alert, messages: list[Message]) -> float:
    """Metres from the vehicle's first fix to the alerted pothole (how far ahead it was when the drive began)."""
    from services.tracking.geodesy import LocalFrame

    fix = next((m for m in messages if isinstance(m, GnssFix) and m.lat_deg is not None), None)
    if fix is None or alert.lat_deg is None or alert.lon_deg is None or fix.lon_deg is None or fix.lat_deg is None:
        return 0.0
    e, n, _ = LocalFrame(fix.lat_deg, fix.lon_deg).to_enu(alert.lat_deg, alert.lon_deg)
    return float((e * e + n * n) ** 0.5)
