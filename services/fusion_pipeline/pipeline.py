"""The fusion pipeline in order: speed/fixes -> odometry; each sweep -> deskew -> ground -> map; band detection.

Two parts, so that slow detection never holds up the sweeps (docs/fusion.md):

* the per-sweep path, :meth:`FusionPipeline.accumulate` (:meth:`~FusionPipeline.prepare`: decode, deskew, ground
  registration; :meth:`~FusionPipeline.insert`: into the local map): bounded, cheap, every sweep in order. It
  returns the band jobs (:class:`BandJob`) it scheduled and, when it can advance, its coverage :class:`Mark`;
* detection, one job at a time: :meth:`~FusionPipeline.window_for` (a copy of the map cells around the band,
  quick), :func:`~services.fusion_pipeline.detect.detect` on it (slow, pure), :meth:`~FusionPipeline.emit` (the
  candidates, camera evidence, the observations).

Two bands of the road are examined as the vehicle moves (every ``stride_m`` of travel): the provisional band
(centroids crossing ``provisional_x_m`` ahead: seen from afar, credible early so the tracker can warn) and the
final band (centroids crossing ``final_x_m``: the LiDAR has seen all it will, the outline is covered as far as
it can be). Each job takes a window of the map around its band (the part that just gained coverage), never the
whole map. :meth:`~FusionPipeline.on_scan` runs a sweep and its jobs in order (the offline evaluation, the
tests); the service runs the jobs in a worker of its own (services/fusion.py, :mod:`.backlog`). Pure logic: no
bus, no clock, no thread.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from edge.config.schema import Config
from edge.messages import CameraFrame, Clock, DetectionBoxes, GnssFix, LidarScan, Observation, VehicleSpeed
from edge.transforms import extrinsic_rt
from services.fusion_pipeline import observation
from services.fusion_pipeline.boxes import BoxContext, CameraView
from services.fusion_pipeline.deskew import Crop, deskew
from services.fusion_pipeline.detect import Candidate, Candidates, DetectConfig, Detection, detect
from services.fusion_pipeline.egomotion import Odometry, compose, inverse
from services.fusion_pipeline.ground import GroundError, GroundFit, GroundRegion, fit_ground
from services.fusion_pipeline.local_map import LocalMap, Window

CLOCK_MISMATCH_NS = 2_000_000_000


@dataclass(frozen=True)
class PipelineConfig:
    cell_m: float = 0.05
    map_length_m: float = 40.0
    crop: Crop = field(default_factory=Crop)
    ground: GroundRegion = field(default_factory=GroundRegion)
    detect: DetectConfig = field(default_factory=DetectConfig)
    final_x_m: float = 1.5
    provisional_x_m: float = 10.0
    stride_m: float = 2.0
    window_back_m: float = 1.5  # window around the band: this far behind its back edge ...
    window_ahead_m: float = 3.2  # ... and this far ahead
    half_width_m: float = 3.6  # the window each side of the vehicle
    accept_half_width_m: float = 2.9  # a pothole's centre this far each side at most (the lane and its edges)
    max_residual_m: float = 0.25  # points farther than this from the sweep's ground plane are not road
    provisional: bool = True
    warmup_m: float = 15.0  # no detection before the vehicle has driven this far (the map starts empty)
    # a pothole counts as passed (for the coverage watermark) once the rear axle is this close to its centroid:
    # the slack of the band's acceptance (0.5 m) is kept back
    coverage_margin_m: float = 0.5

    @classmethod
    def from_config(cls, cfg: Config) -> PipelineConfig:
        f = cfg.fusion
        return cls(
            cell_m=f.cell_m,
            map_length_m=f.map_length_m,
            detect=DetectConfig(min_depth_m=f.min_depth_m, max_brightness=f.metal_brightness or None),
            final_x_m=f.final_x_m,
            provisional_x_m=f.provisional_x_m,
            stride_m=f.stride_m,
            half_width_m=f.half_width_m,
        )


@dataclass
class Counters:
    sweeps: int = 0
    points_in: int = 0
    points_mapped: int = 0
    no_odometry: int = 0
    bad_scan: int = 0
    ground_failed: int = 0
    clock_mismatch: int = 0
    detections: int = 0
    rejected: dict[str, int] = field(default_factory=dict)
    provisional: int = 0
    final: int = 0
    # final observations without evidence because detection ran later than the frame buffer reaches back
    evidence_late: int = 0


@dataclass
class BandState:
    line_m: float
    last_distance: float = -1e9
    done: list[tuple[float, float]] = field(default_factory=list)  # odometry centroids already handled


@dataclass(frozen=True)
class BandJob:
    """One examination of a band: the centroids that crossed ``line_m`` (vehicle frame at ``pose``) over the
    last ``travelled_m`` of road, on the map around them. What the sweep that scheduled it knew: its pose,
    reference time, own stamp and clock, receipt, and the odometry travel at its reference time."""

    band: str  # "final" or "provisional"
    line_m: float
    travelled_m: float
    pose: tuple[float, float, float]
    t_ref_ns: int
    sweep_stamp_ns: int
    clock: Clock
    mono_ns: int
    distance_m: float

    def merged(self, travelled_m: float) -> BandJob:
        """This job over a longer stretch of road behind it (a worker catching up runs several as one)."""
        return replace(self, travelled_m=travelled_m)


@dataclass(frozen=True)
class Mark:
    """A coverage watermark: once the jobs scheduled up to (and with) this sweep are done, every pothole the
    vehicle had passed by ``stamp_ns`` (its odometry travel then: ``distance_m``) has been examined by the final
    band, or never will be."""

    stamp_ns: int
    distance_m: float
    clock: Clock


@dataclass(frozen=True)
class Prepared:
    """A sweep through the first half of the per-sweep path (decoded, deskewed, on the ground), not yet in the
    map: the road points in the odometry frame, their heights and intensities."""

    ox: np.ndarray
    oy: np.ndarray
    z: np.ndarray
    intensity: np.ndarray | None
    stamp_ns: int
    t_ref_ns: int
    pose: tuple[float, float, float]
    clock: Clock


@dataclass(frozen=True)
class Accumulated:
    """A sweep in the map: the jobs it scheduled (final band first), its coverage mark when it advances one,
    and its reference time and odometry travel."""

    jobs: list[BandJob]
    mark: Mark | None
    t_ref_ns: int
    distance_m: float


class FusionPipeline:
    def __init__(
        self, cfg: PipelineConfig, lidar_ext: tuple[np.ndarray, np.ndarray], source: str = "service-fusion"
    ) -> None:
        self.cfg = cfg
        self.r_ext, self.t_ext = lidar_ext
        self.source = source
        self.odo = Odometry()
        self.map = LocalMap(cfg.cell_m, cfg.map_length_m)
        self.candidates = Candidates()
        self.counters = Counters()
        self.errors: list[tuple[str, str]] = []  # (kind, message) for the process's health, drained by it
        self.last_ground: GroundFit | None = None
        self.ground_history: list[GroundFit] = []
        self.bands = {"final": BandState(cfg.final_x_m), "provisional": BandState(cfg.provisional_x_m)}
        # the odometry travel up to which every centroid has been given to a final-band job (or never will be):
        # the first final job looks back at most 2 strides (and the slack) from the line
        self.examined_to_m = cfg.warmup_m + cfg.final_x_m - 2 * cfg.stride_m - 0.5 - cfg.coverage_margin_m
        self.seq = 0
        self.last_sweep_stamp_ns: int | None = None
        self.last_speed: tuple[int, int] | None = None  # (stamp_ns, recv_mono_ns) of the newest speed sample used
        self.last_pose: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self.last_t_ref_ns: int = 0
        self.lidar_clock: Clock | None = None
        self.camera: CameraView | None = None  # set when a camera is configured

    @classmethod
    def from_config(cls, cfg: Config, lidar: str | None = None) -> FusionPipeline:
        name = lidar or cfg.fusion.lidar
        if name not in cfg.lidar:
            raise ValueError(f"[fusion].lidar = {name!r} names no [lidar.{name}] section")
        pipe = cls(PipelineConfig.from_config(cfg), extrinsic_rt(cfg.lidar[name].extrinsic))
        cam = cfg.camera.get(cfg.fusion.camera)
        if cam is not None:
            pipe.camera = CameraView(cam, cfg.fusion.frame_buffer_s)
        return pipe

    # -- inputs --------------------------------------------------------------------------------------------
    def on_speed(self, msg: VehicleSpeed) -> bool:
        used = self.odo.add_speed(msg.stamp_ns, msg.speed_mps, msg.yaw_rate_rps)
        if used:
            self.last_speed = (msg.stamp_ns, msg.recv_mono_ns)
        return used

    def clock_offset_ns(self, msg: LidarScan) -> int:
        """How far the scan's clock runs from the speed's: the stamp difference less the receipt difference, so
        a service that lags behind its inputs (a busy CPU, scans queued) is not taken for a clock mismatch."""
        last = self.odo.last_ns or msg.stamp_ns
        if self.last_speed is None or msg.recv_mono_ns <= 0 or self.last_speed[1] <= 0:
            return msg.stamp_ns - last
        s_stamp, s_mono = self.last_speed
        return (msg.stamp_ns - s_stamp) - (msg.recv_mono_ns - s_mono)

    def on_fix(self, msg: GnssFix) -> bool:
        if not msg.valid:
            return False
        return self.odo.add_gnss(msg.stamp_ns, msg.speed_mps, msg.course_deg)

    def on_frame(self, msg: CameraFrame) -> None:
        if self.camera is not None:
            self.camera.add_frame(msg, self.odo)

    def on_boxes(self, msg: DetectionBoxes, mono_ns: int = 0) -> list[Observation]:
        if self.camera is None or not self.odo.ready:
            return []
        return self.camera.on_boxes(msg, self._box_context(), mono_ns)

    def _box_context(self) -> BoxContext:
        """What the camera view may see of this pipeline while it handles one message of boxes."""
        return BoxContext(
            odo=self.odo,
            map=self.map,
            candidates=self.candidates,
            pose=self.last_pose,
            stamp_ns=self.last_t_ref_ns,
            sweep_stamp_ns=self.last_sweep_stamp_ns,
            clock=self.lidar_clock or "host",
            source=self.source,
            next_seq=self._next_seq,
        )

    def _next_seq(self) -> int:
        """The seq of the next observation out (geometric or camera-only: one sequence)."""
        self.seq += 1
        return self.seq

    def _error(self, kind: str, message: str) -> None:
        self.errors.append((kind, message))
        if len(self.errors) > 100:
            del self.errors[:50]

    def on_scan(self, msg: LidarScan, mono_ns: int = 0) -> list[Observation]:
        """One sweep in, its band jobs run at once, in order; the observations it completes out."""
        acc = self.accumulate(msg, mono_ns)
        if acc is None:
            return []
        out: list[Observation] = []
        for job in acc.jobs:
            out.extend(self.run_job(job))
        return out

    # -- the per-sweep path ------------------------------------------------------------------------------
    def accumulate(
        self, msg: LidarScan, mono_ns: int = 0, hold: tuple[float, float, int] | None = None
    ) -> Accumulated | None:
        """One sweep into the map (:meth:`prepare` then :meth:`insert`); None when it could not be used."""
        prep = self.prepare(msg)
        return self.insert(prep, mono_ns, hold) if prep is not None else None

    def prepare(self, msg: LidarScan) -> Prepared | None:
        """Decode, deskew and register one sweep to the ground; None when it cannot be used (counted). Touches no
        state a detection job reads (the map, the candidates), so it may run while one does."""
        try:
            xyz = msg.xyz.to_numpy()
            toff = msg.t_offset_s.to_numpy()
            if xyz.ndim != 2 or xyz.shape[1] != 3 or toff.shape != (xyz.shape[0],):
                raise ValueError(f"xyz {xyz.shape} and t_offset_s {toff.shape} do not match")
        except ValueError as exc:
            self.counters.bad_scan += 1
            self._error("bad_scan", f"scan seq {msg.seq} from {msg.source}: {exc}")
            return None
        if not self.odo.ready:
            self.counters.no_odometry += 1
            return None
        self.lidar_clock = msg.clock
        stamp = msg.stamp_ns
        offset = self.clock_offset_ns(msg)
        if abs(offset) > CLOCK_MISMATCH_NS:
            # a LiDAR clock off from the speed's (no PPS, a device clock): move the sweep onto the speed's clock
            # (its receipt against the newest speed sample's receipt)
            self.counters.clock_mismatch += 1
            self._error(
                "clock_mismatch",
                f"scan stamp {offset / 1e9:+.1f} s from the speed's clock "
                f"(LiDAR clock {msg.clock}); the sweep placed by its receipt time",
            )
            span_ns = round(float(toff.max()) * 1e9) if toff.size else 0
            stamp -= offset + span_ns  # the sweep is complete when it arrives: its newest point ~ its receipt
        self.counters.sweeps += 1
        self.counters.points_in += int(xyz.shape[0])
        sw = deskew(xyz, toff, stamp, self.r_ext, self.t_ext, self.odo, self.cfg.crop)
        if sw.n_kept == 0:
            return None
        try:
            g = fit_ground(sw.xyz, self.cfg.ground)
            self.last_ground = g
            self.ground_history.append(g)
            if len(self.ground_history) > 600:
                del self.ground_history[:300]
        except GroundError as exc:
            self.counters.ground_failed += 1
            self._error("ground", f"scan seq {msg.seq}: {exc}")
            if self.last_ground is None:
                return None
            g = self.last_ground
        p = sw.xyz
        z = p[:, 2] - g.height(p[:, 0], p[:, 1])
        road = np.abs(z) <= self.cfg.max_residual_m
        ox, oy = compose(sw.pose_ref, p[road, 0], p[road, 1])
        inten = msg.intensity.to_numpy()
        kept_i = inten[sw.keep] if sw.keep is not None and inten.shape == (xyz.shape[0],) else None
        return Prepared(
            ox,
            oy,
            z[road],
            kept_i[road] if kept_i is not None else None,
            msg.stamp_ns,
            sw.t_ref_ns,
            sw.pose_ref,
            msg.clock,
        )

    def insert(self, prep: Prepared, mono_ns: int = 0, hold: tuple[float, float, int] | None = None) -> Accumulated:
        """A prepared sweep into the map (tiles the vehicle has left behind are evicted, except those a pending
        job still needs: ``hold`` = its pose's x, y and reference time), the bands it moves on scheduled."""
        self.counters.points_mapped += self.map.add(prep.ox, prep.oy, prep.z, prep.stamp_ns, prep.intensity)
        self.map.evict(prep.pose[0], prep.pose[1], hold)
        self.last_sweep_stamp_ns = prep.stamp_ns
        self.last_pose = prep.pose
        self.last_t_ref_ns = prep.t_ref_ns
        jobs: list[BandJob] = []
        # the travel up to this sweep, not up to the newest speed sample: a service running behind its inputs
        # (scans queued on a busy CPU) would otherwise skip stretches of road as it catches up
        distance = self.odo.distance_at(prep.t_ref_ns)
        for name, band in self.bands.items():
            if name == "provisional" and not self.cfg.provisional:
                continue
            if distance < self.cfg.warmup_m:
                continue  # the band has not been seen from afar yet (the map starts empty)
            travelled = distance - band.last_distance
            if travelled >= self.cfg.stride_m:
                band.last_distance = distance
                jobs.append(
                    BandJob(
                        name,
                        band.line_m,
                        min(travelled, 2 * self.cfg.stride_m),
                        prep.pose,
                        prep.t_ref_ns,
                        prep.stamp_ns,
                        prep.clock,
                        mono_ns,
                        distance,
                    )
                )
                if name == "final":
                    self.examined_to_m = distance + band.line_m - self.cfg.coverage_margin_m
        mark = Mark(prep.t_ref_ns, distance, prep.clock) if distance <= self.examined_to_m else None
        return Accumulated(jobs, mark, prep.t_ref_ns, distance)

    # -- detection -------------------------------------------------------------------------------------------
    def _window_cells(self, pose: tuple[float, float, float], x_lo: float, x_hi: float) -> tuple[int, int, int, int]:
        hw = self.cfg.half_width_m
        cx = np.array([x_lo, x_lo, x_hi, x_hi])
        cy = np.array([-hw, hw, -hw, hw])
        ox, oy = compose(pose, cx, cy)
        ix0, iy0 = self.map.cell_of(float(ox.min()), float(oy.min()))
        ix1, iy1 = self.map.cell_of(float(ox.max()), float(oy.max()))
        return ix0, iy0, ix1 - ix0 + 1, iy1 - iy0 + 1

    def _band_low(self, job: BandJob) -> float:
        """The back of the band: centroids that crossed the line since the previous run (and slack)."""
        return job.line_m - job.travelled_m - 0.5

    def window_for(self, job: BandJob) -> Window:
        """The map cells a job examines, copied (quick: a detection job then runs on its own data)."""
        c = self.cfg
        ix0, iy0, nx, ny = self._window_cells(
            job.pose, self._band_low(job) - c.window_back_m, job.line_m + c.window_ahead_m
        )
        return self.map.window(ix0, iy0, nx, ny)

    def detect(self, win: Window) -> tuple[list[Detection], list[Detection]]:
        """(accepted, rejected) detections in a job's window (pure, the slow part)."""
        return detect(win, self.cfg.detect)

    def run_job(self, job: BandJob) -> list[Observation]:
        """A job at once: its window, detection, its observations."""
        acc, rej = self.detect(self.window_for(job))
        return self.emit(job, acc, rej)

    def emit(self, job: BandJob, acc: list[Detection], rej: list[Detection]) -> list[Observation]:
        """A job's detections -> candidates -> observations (those whose centroid crossed the band's line in the
        job's stretch of road, once each)."""
        c = self.cfg
        band = self.bands[job.band]
        for r in rej:
            key = r.reason.split(" ")[0]
            self.counters.rejected[key] = self.counters.rejected.get(key, 0) + 1
        lo = self._band_low(job)
        out: list[Observation] = []
        for d in acc:
            vx, vy = inverse(job.pose, np.array([d.x]), np.array([d.y]))
            if not (lo <= float(vx[0]) < job.line_m and abs(float(vy[0])) <= c.accept_half_width_m) or d.touches_edge:
                continue
            if any(math.hypot(d.x - x, d.y - y) < 0.8 for x, y in band.done):
                continue
            if job.band != "final":
                near = self.candidates.nearest(d.x, d.y)
                if near is not None and near.status == "final":
                    continue  # measured finally already (a worker that caught up ran this band late)
            band.done.append((d.x, d.y))
            if len(band.done) > 200:
                del band.done[:100]
            self.counters.detections += 1
            out.append(self._emit(job, d))
        return out

    def _emit(self, job: BandJob, d: Detection) -> Observation:
        cand: Candidate = self.candidates.upsert(d)
        if job.band == "final":
            cand.status = "final"
            cand.det = d
            cand.x, cand.y = d.x, d.y
            self.counters.final += 1
        else:
            self.counters.provisional += 1
        evidence, frame_ns = (None, None)
        if self.camera is not None and job.band == "final":
            evidence, frame_ns = self.camera.evidence(cand, self.odo, now_ns=job.t_ref_ns)
            frames = self.camera.frames
            if evidence is None and frames.frames and frames.frames[-1].stamp_ns - job.t_ref_ns > frames.buffer_ns:
                self.counters.evidence_late += 1
        cand.published += 1
        return observation.build(
            cand,
            pose_ref=job.pose,
            stamp_ns=job.t_ref_ns,
            mono_ns=job.mono_ns,
            seq=self._next_seq(),
            source=self.source,
            clock=job.clock,
            sweep_stamp_ns=job.sweep_stamp_ns or job.t_ref_ns,
            frame_stamp_ns=frame_ns if frame_ns is not None else cand.evidence_stamp_ns,
            evidence=evidence,
        )
