"""`pothole service fusion`: scans, frames, boxes, speed and fixes in; pothole observations (metric) out.

A thin loop around services/fusion_pipeline/pipeline.py: speed and fixes are drained before each scan (so the
sweep is deskewed with the newest odometry), frames and boxes are handed to the camera side when a camera is
configured, every scan is processed in order (a FIFO, not latest-wins: the map needs every sweep). At start-up
the LiDAR mount is checked against the road (the mean ground fit of the first sweeps): a mismatch with the
config is a health warning. Health says which clock the LiDAR stamps came from and where odometry comes from.
"""

from __future__ import annotations

import argparse
import logging
import math
import time

from edge import keys
from edge.bus import Inbox, Publication, Received
from edge.config import Config
from edge.messages import CameraFrame, DetectionBoxes, GnssFix, LidarScan, Observation, VehicleSpeed
from edge.processes import process_name
from edge.runtime import STOP_GRACE_S, Process, run_process
from services.fusion_pipeline.ground import GroundFit
from services.fusion_pipeline.pipeline import FusionPipeline

log = logging.getLogger("services.fusion")

PROCESS = process_name("fusion")
SCAN_WAIT_S = 0.05
MOUNT_CHECK_SWEEPS = 30
STATUS_PERIOD_S = 1.0
SCAN_DEPTH = 40  # scans buffered while the service runs behind (4 s at 10 Hz); beyond, the oldest are dropped
# at stop, buffered scans are still processed this long (within the runtime's stop grace)
STOP_DRAIN_S = min(1.0, 0.7 * STOP_GRACE_S)


def mount_mismatch(fits: list[GroundFit], tol_m: float, tol_deg: float) -> str:
    """ "" when the road lies where the LiDAR's extrinsic says, else what is off (from the mean ground fit)."""
    if not fits:
        return ""
    c = sum(f.c for f in fits) / len(fits)
    pitch = math.degrees(sum(f.pitch_rad for f in fits) / len(fits))
    roll = math.degrees(sum(f.roll_rad for f in fits) / len(fits))
    off = []
    if abs(c) > tol_m:
        off.append(f"road {c * 100:+.1f} cm from z = 0")
    if abs(pitch) > tol_deg:
        off.append(f"pitch {pitch:+.2f} deg")
    if abs(roll) > tol_deg:
        off.append(f"roll {roll:+.2f} deg")
    return ", ".join(off)


def _worker(proc: Process, cfg: Config) -> None:
    bus = proc.require_bus()
    v = cfg.vehicle.id
    f = cfg.fusion
    pipe = FusionPipeline.from_config(cfg)
    pub = bus.publisher(keys.observation(v, "fusion"), Observation)
    last_frame_mono = 0.0

    def on_speed(r: Received[VehicleSpeed]) -> None:
        proc.health.input("speed")
        pipe.on_speed(r.msg)

    def on_fix(r: Received[GnssFix]) -> None:
        proc.health.input("fix")
        pipe.on_fix(r.msg)

    def on_frame(r: Received[CameraFrame]) -> None:
        nonlocal last_frame_mono
        proc.health.input("frame")
        last_frame_mono = time.monotonic()
        pipe.on_frame(r.msg)

    def on_boxes(r: Received[DetectionBoxes]) -> None:
        proc.health.input("boxes")
        for o in pipe.on_boxes(r.msg, time.monotonic_ns()):
            pub.put(o)
            proc.health.output("observation")

    # every scan in order (the map needs every sweep); before each, speed and fixes (the sweep is deskewed with
    # the newest odometry), then the camera's frames and boxes
    inbox = bus.inbox(LidarScan)
    scan_sub = inbox.primary(keys.lidar_scan(v, f.lidar), depth=SCAN_DEPTH)
    for can_name in cfg.can:
        inbox.side(keys.vehicle_speed(v, can_name), VehicleSpeed, on_speed)
    for gnss_name in cfg.gnss:
        inbox.side(keys.gnss_fix(v, gnss_name), GnssFix, on_fix)
    camera = pipe.camera is not None
    if camera:
        inbox.side(keys.camera_frame(v, f.camera), CameraFrame, on_frame, latest=True, depth=4)
    detector = camera and cfg.detector.enabled
    if detector:
        inbox.side(keys.detector_boxes(v, f.camera), DetectionBoxes, on_boxes)
    proc.health.set_device("n/a")
    proc.health.set_state("starting", "waiting for speed and scans")
    log.info(
        "fusion lidar=%s camera=%s can=%s gnss=%s detector=%s",
        f.lidar,
        f.camera if pipe.camera else None,
        list(cfg.can),
        list(cfg.gnss),
        detector,
    )
    mount_checked = False
    last_status = 0.0
    lag_max_s = 0.0  # newest scan's stamp to its processing (host clock): how far behind the sweeps it ran
    while proc.running:
        proc.progress()
        rs = inbox.next(SCAN_WAIT_S)
        if rs is not None:
            proc.health.input("scan")
            lag_max_s = max(lag_max_s, (time.time_ns() - rs.msg.stamp_ns) / 1e9)
            for o in pipe.on_scan(rs.msg, time.monotonic_ns()):
                pub.put(o)
                proc.health.output("observation")
                _log_observation(o)
        for kind, msg in pipe.errors:
            proc.health.error(kind, msg)
            log.warning("%s: %s", kind, msg)
        pipe.errors.clear()
        if not mount_checked and len(pipe.ground_history) >= MOUNT_CHECK_SWEEPS:
            mount_checked = True
            off = mount_mismatch(pipe.ground_history[:MOUNT_CHECK_SWEEPS], f.ground_tolerance_m, f.ground_tolerance_deg)
            if off:
                proc.health.error(
                    "mount_mismatch",
                    f"[lidar.{f.lidar}].extrinsic disagrees with the road: {off}"
                    " (run `pothole calibrate lidar-ground`)",
                )
                log.warning("LiDAR mount disagrees with the road: %s", off)
        now = time.monotonic()
        if now - last_status >= STATUS_PERIOD_S:
            last_status = now
            _status(proc, pipe, mount_checked, now - last_frame_mono if camera else None, scan_sub.dropped)
    drained = _drain_backlog(proc, pipe, inbox, pub)
    c = pipe.counters
    log.info(
        "fusion stopping: sweeps=%d (%d of them buffered, processed at stop) scans_dropped=%d lag_max=%.2fs "
        "provisional=%d final=%d no_odometry=%d bad_scan=%d ground_failed=%d",
        c.sweeps,
        drained,
        scan_sub.dropped,
        lag_max_s,
        c.provisional,
        c.final,
        c.no_odometry,
        c.bad_scan,
        c.ground_failed,
    )


def _drain_backlog(proc: Process, pipe: FusionPipeline, inbox: Inbox[LidarScan], pub: Publication[Observation]) -> int:
    """At stop, the scans already received and not yet processed (the service ran behind): processed while
    STOP_DRAIN_S lasts, so a pothole the vehicle has just passed is still measured. The number processed."""
    deadline = time.monotonic() + STOP_DRAIN_S
    n = 0
    while time.monotonic() < deadline:
        rs = inbox.next(0)
        if rs is None:
            break
        n += 1
        for o in pipe.on_scan(rs.msg, time.monotonic_ns()):
            pub.put(o)
            proc.health.output("observation")
            _log_observation(o)
    return n


def _log_observation(o: Observation) -> None:
    log.info(
        "observation %s id=%d x=%.2f y=%.2f depth=%.1fmm area=%.3fm2 coverage=%.2f conf=%.2f",
        o.status,
        o.track_id,
        o.position_m[0],
        o.position_m[1],
        (o.depth_max_m or 0) * 1000,
        o.area_m2 or 0,
        o.coverage,
        o.confidence,
    )


def _status(
    proc: Process, pipe: FusionPipeline, mount_checked: bool, frame_age_s: float | None, scans_dropped: int = 0
) -> None:
    c = pipe.counters
    notes = []
    if scans_dropped:
        notes.append(f"{scans_dropped} scans dropped (fell behind: the map has gaps)")
    clock = pipe.lidar_clock
    if clock in ("host", "device"):
        notes.append(f"LiDAR clock {clock} (no PPS: host receipt time)")
    if pipe.odo.source == "gnss":
        notes.append("odometry from GNSS speed/course (no CAN speed)")
    if frame_age_s is not None and frame_age_s > 2.0:
        notes.append("no camera frames (observations without evidence)")
    degraded = bool(notes) or c.clock_mismatch > 0
    text = (
        f"sweeps={c.sweeps} dropped={scans_dropped} mapped={c.points_mapped} provisional={c.provisional} "
        f"final={c.final} odometry={pipe.odo.source} lidar_clock={clock} tiles={len(pipe.map.tiles)}"
    )
    if notes:
        text += "; " + "; ".join(notes)
    if not pipe.odo.ready or c.sweeps == 0:
        proc.health.set_state("starting", text)
    else:
        proc.health.set_state("degraded" if degraded else "ok", text)


def run(cfg: Config, args: argparse.Namespace) -> int:
    return run_process(PROCESS, cfg, lambda proc: _worker(proc, cfg), log_level=getattr(args, "log_level", "INFO"))
