"""`pothole service fusion`: scans, frames, boxes, speed and fixes in; pothole observations (metric) out.

Two loops around services/fusion_pipeline/pipeline.py (docs/fusion.md):

* the worker (the process's own loop) drains speed and fixes before each scan (so the sweep is deskewed with the
  newest odometry), hands frames and boxes to the camera side when a camera is configured, and takes every scan
  in order through the per-sweep path (decode, deskew, ground, into the map: a FIFO, not latest-wins: the map
  needs every sweep); the band jobs each sweep schedules go to the backlog (services/fusion_pipeline/backlog.py);
* the detection thread runs those jobs (window, detection, observations), as a batch over a whole stretch of
  road when it is behind, and after the final band's jobs of a sweep publishes the coverage watermark
  (``observation/fusion/coverage``). Slow detection delays observations; it never holds up a sweep.

The map, the candidates, the camera view and the backlog are guarded by one lock, held only for the quick parts
(a sweep into the map, a window copied out, a job's observations built and published); the slow parts (the
sweep's deskew and ground fit, detection itself) run outside it (numpy and OpenCV release the GIL in part).

At start-up the LiDAR mount is checked against the road (the mean ground fit of the first sweeps): a mismatch with
the config is a health warning. Health says which clock the LiDAR stamps came from, where odometry comes from,
and how it keeps up (RealTime in sweeps: received, processed, dropped = gaps in the driver's scan sequence or
FIFO overflow, lag; the detection backlog in the status). At stop the buffered scans and detection jobs are worked
through within the runtime's stop grace and a last watermark is published.
"""

from __future__ import annotations

import argparse
import logging
import math
import threading
import time

from edge import keys
from edge.bus import Inbox, Publication, Received, Subscription
from edge.config import Config
from edge.messages import CameraFrame, Coverage, DetectionBoxes, GnssFix, LidarScan, Observation, VehicleSpeed
from edge.processes import process_name
from edge.runtime import STOP_GRACE_S, Process, run_process
from services.fusion_pipeline.backlog import Backlog
from services.fusion_pipeline.ground import GroundFit
from services.fusion_pipeline.intake import SweepIntake
from services.fusion_pipeline.pipeline import FusionPipeline, Mark

log = logging.getLogger("services.fusion")

PROCESS = process_name("fusion")
SCAN_WAIT_S = 0.05
MOUNT_CHECK_SWEEPS = 30
STATUS_PERIOD_S = 1.0
SCAN_DEPTH = 40  # scans buffered while the service runs behind (4 s at 10 Hz); beyond, the oldest are dropped
# at stop, buffered scans and detection jobs are still worked through this long (within the runtime's stop grace)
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


class DetectionThread:
    """The detection thread and what it shares with the worker (the lock, the backlog, the publishers)."""

    def __init__(
        self,
        proc: Process,
        pipe: FusionPipeline,
        pub: Publication[Observation],
        coverage_pub: Publication[Coverage],
        delay_s: float = 0.0,
    ) -> None:
        self.proc = proc
        self.pipe = pipe
        self.pub = pub
        self.coverage_pub = coverage_pub
        self.delay_s = delay_s
        c = pipe.cfg
        self.backlog = Backlog(limit_m=proc.cfg.fusion.detection_backlog_m, stale_m=c.provisional_x_m - c.final_x_m)
        self.cond = threading.Condition()  # the lock over the pipeline's shared state and the backlog
        self.stopping = False  # at stop: the backlog is worked through until `deadline`, provisional jobs shed
        self.deadline = math.inf
        self.closed = False  # nothing more is published (the worker has published the last watermark)
        self.idle = True  # nothing taken and not yet done
        self.failure: BaseException | None = None
        self.exited = False  # the thread has returned (done, closed, failed, or out of time at stop)
        self.job_s = 0.0  # how long a job took (running mean): at stop, a job that would overrun is not started
        self.coverage_seq = 0
        self.thread = threading.Thread(target=self._run, name="detection", daemon=True)

    def start(self) -> None:
        self.thread.start()

    def _run(self) -> None:
        try:
            self._loop()
        except Exception as exc:
            self.failure = exc
            log.exception("detection failed: %s", exc)
        finally:
            with self.cond:
                self.exited = True
                self.cond.notify_all()

    def _loop(self) -> None:
        while True:
            with self.cond:
                while not self.closed and not len(self.backlog) and not (self.stopping and self.idle):
                    self.cond.wait()
                if self.closed or not len(self.backlog):
                    return  # closed, or stopping with the backlog done
                batch = self.backlog.take(at_stop=self.stopping)
                self.idle = False
            if batch is None:
                continue
            for job in batch.jobs:
                if self.stopping and time.monotonic() + self.job_s > self.deadline:
                    return  # at stop: it would not finish in time (the rest is counted as unfinished)
                t0 = time.monotonic()
                with self.cond:
                    win = self.pipe.window_for(job)
                acc, rej = self.pipe.detect(win)
                if self.delay_s > 0:
                    time.sleep(self.delay_s)  # [fusion].detect_delay_s: tests only
                with self.cond:
                    if self.closed:
                        return
                    for o in self.pipe.emit(job, acc, rej):
                        self.pub.put(o)
                        self.proc.health.output("observation")
                        _log_observation(o)
                    self.backlog.job_done()
                dt = time.monotonic() - t0
                self.job_s = dt if self.job_s == 0 else 0.8 * self.job_s + 0.2 * dt
            with self.cond:
                if self.closed:
                    return
                if batch.mark is not None:
                    self._publish_coverage(batch.mark)
                self.backlog.done()
                self.idle = True
                self.cond.notify_all()

    def _publish_coverage(self, mark: Mark, behind_s: float | None = None) -> None:
        """A watermark (the caller holds the lock): after the observations it covers, on a publisher of their QoS."""
        newest_ns = self.backlog.newest[0] if self.backlog.newest is not None else mark.stamp_ns
        self.coverage_pub.put(
            Coverage(
                stamp_ns=mark.stamp_ns,
                recv_mono_ns=time.monotonic_ns(),
                seq=self.coverage_seq,
                source=self.pipe.source,
                clock=mark.clock,
                pipeline="fusion",
                distance_m=round(mark.distance_m, 3),
                behind_s=round(max(0.0, (newest_ns - mark.stamp_ns) / 1e9) if behind_s is None else behind_s, 3),
                last_observation_seq=self.pub.last_seq,
            )
        )
        self.coverage_seq += 1

    def finish(self, deadline: float) -> int:
        """At stop: the backlog worked through until ``deadline`` (monotonic), then a last watermark at the newest
        sweep (nothing more will be published: every pothole passed by then has had its final observation or never
        will). The number of jobs left undone."""
        with self.cond:
            self.stopping = True
            self.deadline = deadline
            self.cond.notify_all()
            self.cond.wait_for(
                lambda: (self.idle and not len(self.backlog)) or self.exited,
                max(0.0, deadline - time.monotonic()),
            )
            self.closed = True
            self.cond.notify_all()
            left = self.backlog.pending()
            if self.backlog.newest is not None:
                t_ref, distance = self.backlog.newest
                self._publish_coverage(Mark(t_ref, distance, self.pipe.lidar_clock or "host"), behind_s=0.0)
            return left


def _worker(proc: Process, cfg: Config) -> None:
    bus = proc.require_bus()
    v = cfg.vehicle.id
    f = cfg.fusion
    pipe = FusionPipeline.from_config(cfg)
    pub = bus.publisher(keys.observation(v, "fusion"), Observation)
    det = DetectionThread(proc, pipe, pub, bus.publisher(keys.coverage(v, "fusion"), Coverage), f.detect_delay_s)
    intake = SweepIntake()
    last_frame_mono = 0.0

    def on_speed(r: Received[VehicleSpeed]) -> None:
        proc.health.input("speed")
        pipe.on_speed(r.msg)  # the odometry is the worker's alone (jobs carry the poses they need)

    def on_fix(r: Received[GnssFix]) -> None:
        proc.health.input("fix")
        pipe.on_fix(r.msg)

    def on_frame(r: Received[CameraFrame]) -> None:
        nonlocal last_frame_mono
        proc.health.input("frame")
        last_frame_mono = time.monotonic()
        with det.cond:  # the frame buffer is read by the jobs' evidence
            pipe.on_frame(r.msg)

    def on_boxes(r: Received[DetectionBoxes]) -> None:
        proc.health.input("boxes")
        with det.cond:  # the candidates, the observation seq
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
        "fusion lidar=%s camera=%s can=%s gnss=%s detector=%s detection_backlog=%.0fm%s",
        f.lidar,
        f.camera if pipe.camera else None,
        list(cfg.can),
        list(cfg.gnss),
        detector,
        f.detection_backlog_m,
        f" detect_delay={f.detect_delay_s}s (tests only)" if f.detect_delay_s else "",
    )
    det.start()
    mount_checked = False
    last_status = 0.0
    while proc.running:
        proc.progress()
        if det.failure is not None:
            raise RuntimeError(f"the detection thread failed: {det.failure}") from det.failure
        rs = inbox.next(SCAN_WAIT_S)
        if rs is not None:
            proc.health.input("scan")
            _sweep(rs.msg, pipe, det, intake)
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
            _status(proc, pipe, det, intake, scan_sub, mount_checked, now - last_frame_mono if camera else None)
    deadline = time.monotonic() + STOP_DRAIN_S
    drained = _drain_backlog(inbox, pipe, det, intake, deadline)
    unfinished = det.finish(deadline)
    _status(proc, pipe, det, intake, scan_sub, mount_checked, None)  # the final counters, for the last Health
    c = pipe.counters
    b = det.backlog.counters
    log.info(
        "fusion stopping: sweeps=%d (%d of them buffered, processed at stop) received=%d scans_dropped=%d "
        "lag_max=%.2fs provisional=%d final=%d no_odometry=%d bad_scan=%d ground_failed=%d detection_jobs=%d "
        "merged=%d provisional_shed=%d detection_overrun=%d (%.0fm) unfinished_at_stop=%d",
        c.sweeps,
        drained,
        scan_sub.received,
        intake.dropped(scan_sub.dropped),
        intake.lag_max_s,
        c.provisional,
        c.final,
        c.no_odometry,
        c.bad_scan,
        c.ground_failed,
        b.jobs,
        b.merged,
        b.shed,
        b.overrun,
        b.overrun_m,
        unfinished,
    )


def _sweep(msg: LidarScan, pipe: FusionPipeline, det: DetectionThread, intake: SweepIntake) -> None:
    """One scan through the per-sweep path; its band jobs to the detection thread."""
    missing = intake.scan(msg.source, msg.seq, msg.stamp_ns, time.time_ns())
    if missing:
        log.warning("%d sweeps missing before scan seq %d from %s (lost on the way)", missing, msg.seq, msg.source)
    prep = pipe.prepare(msg)  # deskew and ground fit: outside the lock
    if prep is None:
        return
    with det.cond:
        acc = pipe.insert(prep, time.monotonic_ns(), det.backlog.hold())
        dropped = det.backlog.push(acc)
        det.cond.notify_all()
    if dropped:
        behind_s, behind_m = det.backlog.behind()
        log.warning(
            "detection overrun: %d jobs dropped (detection %.0f m / %.1f s behind, over [fusion].detection_backlog_m)",
            dropped,
            behind_m,
            behind_s,
        )


def _drain_backlog(
    inbox: Inbox[LidarScan], pipe: FusionPipeline, det: DetectionThread, intake: SweepIntake, deadline: float
) -> int:
    """At stop, the scans already received and not yet processed (the service ran behind): through the per-sweep
    path until ``deadline``, so a pothole the vehicle has just passed is still measured. The number processed."""
    n = 0
    while time.monotonic() < deadline:
        rs = inbox.next(0)
        if rs is None:
            break
        n += 1
        _sweep(rs.msg, pipe, det, intake)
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
    proc: Process,
    pipe: FusionPipeline,
    det: DetectionThread,
    intake: SweepIntake,
    scan_sub: Subscription[LidarScan],
    mount_checked: bool,
    frame_age_s: float | None,
) -> None:
    c = pipe.counters
    with det.cond:
        behind_s, behind_m = det.backlog.behind()
        b = det.backlog.counters
        shed, overrun, overrun_m = b.shed, b.overrun, b.overrun_m
        pending = det.backlog.pending()
    dropped = intake.dropped(scan_sub.dropped)
    shedding = ""
    if shed and behind_m > pipe.cfg.provisional_x_m - pipe.cfg.final_x_m:
        shedding = f"provisional band: {shed} jobs shed, detection {behind_s:.1f} s behind (final band only)"
    proc.health.set_realtime(intake.realtime(scan_sub.received, scan_sub.dropped, shedding))
    notes = []
    if dropped:
        notes.append(f"{dropped} sweeps dropped (fell behind or lost on the way: the map has gaps)")
    if overrun:
        notes.append(
            f"detection overrun: {overrun} jobs dropped ({overrun_m:.0f} m of road not examined: detection fell "
            "more than [fusion].detection_backlog_m behind)"
        )
    clock = pipe.lidar_clock
    if clock in ("host", "device"):
        notes.append(f"LiDAR clock {clock} (no PPS: host receipt time)")
    if pipe.odo.source == "gnss":
        notes.append("odometry from GNSS speed/course (no CAN speed)")
    if frame_age_s is not None and frame_age_s > 2.0:
        notes.append("no camera frames (observations without evidence)")
    if c.evidence_late:
        notes.append(
            f"{c.evidence_late} final observations without evidence (detection ran later than "
            "[fusion].frame_buffer_s behind the camera)"
        )
    degraded = bool(notes) or c.clock_mismatch > 0
    text = (
        f"sweeps={c.sweeps} received={scan_sub.received} dropped={dropped} mapped={c.points_mapped} "
        f"provisional={c.provisional} final={c.final} detection_behind={behind_s:.1f}s/{behind_m:.0f}m "
        f"jobs_pending={pending} overrun={overrun} odometry={pipe.odo.source} lidar_clock={clock} "
        f"tiles={len(pipe.map.tiles)}"
    )
    if notes:
        text += "; " + "; ".join(notes)
    if not pipe.odo.ready or c.sweeps == 0:
        proc.health.set_state("starting", text)
    else:
        proc.health.set_state("degraded" if degraded else "ok", text)


def run(cfg: Config, args: argparse.Namespace) -> int:
    return run_process(PROCESS, cfg, lambda proc: _worker(proc, cfg), log_level=getattr(args, "log_level", "INFO"))
