"""Found potholes for the truth matcher: from a queue file, or from an offline run of the tracker engine."""

from __future__ import annotations

import math
import tempfile
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

from edge.config import Config
from edge.messages import Alert, Coverage, GnssFix, Message, Observation, TimeStatus, VehicleSpeed
from edge.queue import Queue
from edge.queue.store import StoredPothole
from services.tracker import provenance_base
from services.tracking.engine import TrackerEngine

_M_PER_DEG_LAT = 111_320.0


def found_item(p: StoredPothole) -> dict[str, Any]:
    """One queue record in the matcher's found-list format (outline back to lat/lon about its centre)."""
    item: dict[str, Any] = {
        "id": p.uuid,
        "lat": p.lat_deg,
        "lon": p.lon_deg,
        "depth_max_m": p.depth_max_m,
        "area_m2": p.area_m2,
        "volume_m3": p.volume_m3,
        "severity_fhwa": p.severity_fhwa,
        "score": p.score,
        "pipelines": p.pipelines,
        "observations": p.observations,
    }
    if len(p.outline_enu_m) >= 3:
        m_per_deg_lon = _M_PER_DEG_LAT * math.cos(math.radians(p.lat_deg))
        item["outline"] = [[p.lat_deg + n / _M_PER_DEG_LAT, p.lon_deg + e / m_per_deg_lon] for e, n in p.outline_enu_m]
    return item


def found_from_queue(path: str | Path) -> list[dict[str, Any]]:
    with Queue(str(path), readonly=True) as q:
        return [found_item(p) for p in q.potholes()]


def replay(
    cfg: Config,
    messages: Iterable[Message],
    pipelines: set[str],
    queue: Queue,
    on_alert: Callable[[Alert], None] | None = None,
) -> TrackerEngine:
    """Feed recorded fixes, speeds, time status and the observations and coverage watermarks of ``pipelines``
    through a tracker engine writing ``queue``, ticking every 0.1 s of data time like the real tracker; flushed at
    the end. The recording is in arrival order, so each watermark comes after the observations it covers; a
    recording without watermarks (older ones) replays as the tracker ran then."""
    gnss = next(iter(cfg.gnss.values()), None)
    antenna = gnss.antenna.xyz_m if gnss else (0.0, 0.0, 0.0)
    engine = TrackerEngine(
        cfg.tracker,
        queue,
        (antenna[0], antenna[1]),
        provenance_base(cfg),
        source="offline",
        publish_alert=on_alert or (lambda _a: None),
        publish_pothole=lambda _p: None,
    )
    last_tick = 0
    for m in messages:
        if isinstance(m, GnssFix):
            engine.on_fix(m)
        elif isinstance(m, VehicleSpeed):
            engine.on_speed(m)
        elif isinstance(m, TimeStatus):
            engine.on_time(m)
        elif isinstance(m, Observation) and m.pipeline in pipelines:
            engine.on_observation(m)
        elif isinstance(m, Coverage) and m.pipeline in pipelines:
            engine.on_coverage(m)
        if engine.now_ns - last_tick >= 100_000_000:
            engine.tick()
            last_tick = engine.now_ns
    engine.flush()
    return engine


def track_offline(cfg: Config, messages: Iterable[Message], pipelines: set[str]) -> list[dict[str, Any]]:
    """What the tracker would have stored from ``pipelines``' observations alone."""
    with tempfile.TemporaryDirectory(prefix="pothole-offline-") as tmp:
        queue = Queue(str(Path(tmp) / "queue.sqlite"), targets=[])
        replay(cfg, messages, pipelines, queue)
        found = [found_item(p) for p in queue.potholes()]
        queue.close()
        return found
