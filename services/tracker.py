"""`pothole service tracker`: observations, fixes and speed in; alerts, potholes and queue records out.

A thin loop around services/tracking/engine.py: its inbox drains fixes/speed/time before each observation
(so an observation is placed with the newest pose), it gives the engine the coverage watermarks of the pipelines
the config runs once every observation that arrived before them is in, it ticks the engine, and at stop makes
every open track final. The queue path is [queue].path unless --queue overrides it.
"""

from __future__ import annotations

import argparse
import hashlib
import logging
import time
from pathlib import Path

import msgspec

from edge import keys
from edge.bus import Inbox, Received
from edge.config import Config, to_toml
from edge.messages import Alert, Coverage, GnssFix, Observation, Pothole, RealTime, TimeStatus, VehicleSpeed
from edge.processes import process_name
from edge.queue import Queue, QueueError
from edge.queue.store import SOFTWARE_VERSION
from edge.runtime import Process, run_process
from services.tracking.engine import ProvenanceBase, TrackerEngine

log = logging.getLogger("services.tracker")

PROCESS = process_name("tracker")
OBS_WAIT_S = 0.02
TICK_S = 0.1


def _sha(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()[:16]


def provenance_base(cfg: Config) -> ProvenanceBase:
    calib = msgspec.json.encode(
        {
            "lidar": {k: v.extrinsic for k, v in cfg.lidar.items()},
            "camera": {k: (v.extrinsic, v.intrinsics) for k, v in cfg.camera.items()},
            "gnss": {k: v.antenna for k, v in cfg.gnss.items()},
        }
    )
    models = b""
    for path in (cfg.detector.model if cfg.detector.enabled else "", cfg.mono.depth_model):
        if path and Path(path).is_file():
            models += Path(path).read_bytes()
    return ProvenanceBase(SOFTWARE_VERSION, _sha(to_toml(cfg).encode()), _sha(calib), _sha(models) if models else "")


def _worker(proc: Process, cfg: Config, queue_path: str) -> None:
    bus = proc.require_bus()
    try:
        queue = Queue(
            queue_path,
            targets=[t.url for t in cfg.sync.targets],
            max_db_bytes=cfg.queue.max_db_bytes,
            evidence_max_bytes=cfg.queue.evidence_max_bytes,
        )
    except QueueError as exc:
        proc.health.error("queue_open", str(exc))
        proc.health.set_state("error", str(exc))
        log.error("cannot open the queue: %s", exc)
        raise
    log.info("queue open path=%s pragmas=%s", queue_path, queue.pragmas())
    v = cfg.vehicle.id
    alert_pub = bus.publisher(keys.tracker_alert(v), Alert)
    pothole_pub = bus.publisher(keys.tracker_pothole(v), Pothole)
    gnss_name = next(iter(cfg.gnss), None)
    antenna = cfg.gnss[gnss_name].antenna.xyz_m if gnss_name else (0.0, 0.0, 0.0)
    engine = TrackerEngine(
        cfg.tracker,
        queue,
        (antenna[0], antenna[1]),
        provenance_base(cfg),
        source=PROCESS,
        publish_alert=alert_pub.put,
        publish_pothole=pothole_pub.put,
        health=proc.health,
    )
    watermarks: list[Coverage] = []  # drained with the side streams, given to the engine after the observations
    inbox = _inbox(proc, cfg, engine, watermarks)
    proc.health.set_device("n/a")
    log.info("tracking drive=%s gnss=%s can=%s", engine.drive_id, list(cfg.gnss), list(cfg.can))
    last_tick = 0.0
    handled, lag_s, lag_max_s = 0, 0.0, 0.0
    try:
        while proc.running:
            proc.progress()
            ro = inbox.next(OBS_WAIT_S)
            while ro is not None:  # every observation buffered, then the watermarks, then the tick
                proc.health.input("observation")
                engine.on_observation(ro.msg)
                handled += 1
                lag_s = max(0.0, (time.time_ns() - ro.msg.stamp_ns) / 1e9)  # what it saw, to when it is tracked
                lag_max_s = max(lag_max_s, lag_s)
                ro = inbox.next(0)
            # next(0) came back empty after draining the side streams: every observation that arrived before the
            # watermarks drained so far has been handled, so they may vouch for it (a watermark travels on its
            # pipeline's publisher behind the observations it covers; given earlier, it would close their tracks)
            for w in watermarks:
                engine.on_coverage(w)
            watermarks.clear()
            now = time.monotonic()
            if now - last_tick >= TICK_S:
                engine.tick()
                last_tick = now
                proc.health.set_realtime(_realtime(inbox, handled, lag_s, lag_max_s))
    finally:
        engine.flush()
        proc.health.set_realtime(_realtime(inbox, handled, lag_s, lag_max_s))
        c = engine.counters
        log.info(
            "stopped stored=%d updated=%d not_seen=%d alerts=%d dead_reckoning=%d rejected=%d waiting=%d "
            "coverage=%s coverage_timeouts=%d",
            c.stored,
            c.updated,
            c.not_seen,
            c.alerts,
            c.placed_dead_reckoning,
            c.rejected,
            c.pending_writes,
            ",".join(f"{p}:{engine.coverage.behind_s(p, engine.now_ns):.1f}s" for p in sorted(engine.coverage.marks))
            or "-",
            engine.coverage.timeouts,
        )
        queue.close()


def _inbox(proc: Process, cfg: Config, engine: TrackerEngine, watermarks: list[Coverage]) -> Inbox[Observation]:
    """Both pipelines' observations (in arrival order), each after the fixes, speed and time status that came
    before it (an observation is placed with the newest pose); the coverage watermarks of the pipelines the
    config runs are collected in ``watermarks`` for the loop to apply after the observations."""
    v = cfg.vehicle.id
    inbox = proc.require_bus().inbox(Observation)
    for p in ("fusion", "mono"):
        inbox.primary(keys.observation(v, p))

    def on_coverage(r: Received[Coverage]) -> None:
        proc.health.input("coverage")
        watermarks.append(r.msg)

    def on_fix(r: Received[GnssFix]) -> None:
        proc.health.input("fix")
        engine.on_fix(r.msg)

    def on_speed(r: Received[VehicleSpeed]) -> None:
        proc.health.input("speed")
        engine.on_speed(r.msg)

    for g in cfg.gnss:
        inbox.side(keys.gnss_fix(v, g), GnssFix, on_fix)
    for c in cfg.can:
        inbox.side(keys.vehicle_speed(v, c), VehicleSpeed, on_speed)
    for g in cfg.gnss:
        inbox.side(keys.gnss_time(v, g), TimeStatus, lambda r: engine.on_time(r.msg))
    for p in running_pipelines(cfg):
        inbox.side(keys.coverage(v, p), Coverage, on_coverage)
    return inbox


def _realtime(inbox: Inbox[Observation], handled: int, lag_s: float, lag_max_s: float) -> RealTime:
    """The tracker's real time: observations received and handled (it sheds nothing: every one is tracked),
    lost ones (its FIFOs overflowing), and how late observations reach it (their stamp to their tracking)."""
    obs = [s for s in inbox.subscriptions if s.cls is Observation]
    return RealTime(
        unit="observations",
        received=sum(s.received for s in obs),
        processed=handled,
        dropped=sum(s.dropped for s in inbox.subscriptions),
        lag_s=round(lag_s, 3),
        lag_max_s=round(lag_max_s, 3),
    )


def running_pipelines(cfg: Config) -> list[str]:
    """The pipelines the config runs (whose coverage watermarks the tracker waits for once they publish one)."""
    return [p for p, on in (("fusion", cfg.fusion.enabled), ("mono", cfg.mono.enabled)) if on]


def run(cfg: Config, args: argparse.Namespace) -> int:
    queue_path = getattr(args, "queue", None) or cfg.queue.path
    return run_process(
        PROCESS, cfg, lambda proc: _worker(proc, cfg, queue_path), log_level=getattr(args, "log_level", "INFO")
    )
