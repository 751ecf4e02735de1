"""The tracker's state machine: pose, open tracks, known potholes around, alerts, writes to the queue.

No bus here: the process loop (services/tracker.py) feeds messages in and hands publish callbacks over,
so this runs the same under a test. "Now" is data time: the newest stamp seen (fix, speed, observation),
so a replay at any rate behaves as the drive did.
"""

from __future__ import annotations

import logging
import math
import time
import uuid as uuidlib
from collections.abc import Callable
from dataclasses import dataclass, field

from edge.config.schema import TrackerConfig
from edge.health import HealthTracker
from edge.messages import Alert, GnssFix, Observation, Pothole, TimeStatus, VehicleSpeed
from edge.queue import DriveTrack, ObservationRow, PotholeRecord, Provenance, Queue, QueueError, QueueFullError
from edge.queue.store import MEASUREMENT_FIELDS, StoredPothole
from services.tracking.alerts import AlertSpec, known_pothole_alert, new_pothole_alert
from services.tracking.associate import Associator, Track
from services.tracking.fuse import SEVERITY_RANK, Fused, fuse, merge_position, observation_severity
from services.tracking.georef import PlacedObservation, place
from services.tracking.pose import PoseEstimator

log = logging.getLogger("services.tracker")

MAX_PENDING_OBS = 10_000
KNOWN_REFRESH_S = 2.0
RETRY_S = 2.0
DRIVE_TRACK_FLUSH_POINTS = 30
# methods whose provisional observations preview a final measurement of the same pipeline (the fusion
# profile chain measures every candidate again once it is passed); camera-only candidates stay provisional
PREVIEW_METHODS = frozenset({"profile", "profile+box"})


@dataclass
class ProvenanceBase:
    software_version: str
    config_hash: str
    calibration_hash: str
    model_hash: str


@dataclass
class _Known:
    pothole: StoredPothole
    east_m: float
    north_m: float
    in_view: bool = False
    alerted: bool = False
    passed_ns: int | None = None  # data time at which the vehicle was first far enough past it


@dataclass
class _PendingWrite:
    describe: str
    attempt: Callable[[], None]
    last_try_mono: float = 0.0


@dataclass
class Counters:
    stored: int = 0
    updated: int = 0
    not_seen: int = 0
    alerts: int = 0
    placed_dead_reckoning: int = 0
    rejected: int = 0
    pending_writes: int = 0
    extra: dict[str, int] = field(default_factory=dict)


class TrackerEngine:
    def __init__(
        self,
        tcfg: TrackerConfig,
        queue: Queue,
        antenna_xy_m: tuple[float, float],
        provenance: ProvenanceBase,
        *,
        source: str,
        publish_alert: Callable[[Alert], None],
        publish_pothole: Callable[[Pothole], None],
        health: HealthTracker | None = None,
        drive_id: str | None = None,
    ) -> None:
        self.cfg = tcfg
        self.queue = queue
        self.prov = provenance
        self.source = source
        self.publish_alert = publish_alert
        self.publish_pothole = publish_pothole
        self.health = health or HealthTracker()
        self.drive_id = drive_id or str(uuidlib.uuid4())
        self.pose = PoseEstimator(
            antenna_xy_m,
            max_fix_gap_s=tcfg.max_fix_gap_s,
            default_sigma_m=tcfg.gnss_sigma_m,
            drift_per_m=tcfg.dead_reckoning_drift,
        )
        self.assoc = Associator(tcfg.gate_m)
        self.now_ns = 0
        self.synced: bool | None = None
        self.pending_obs: list[Observation] = []
        self.pending_writes: list[_PendingWrite] = []
        self.known: dict[str, _Known] = {}
        self.claimed: set[str] = set()  # known potholes matched by a track in this drive
        self._known_refreshed_ns = 0
        self._known_centre: tuple[float, float] | None = None
        self._track_points: list[tuple[int, float, float]] = []
        self._last_track_point_ns = 0
        self._alert_seq = 0
        self._pothole_seq = 0
        self._alerted_keys: dict[tuple[str, int], int] = {}
        self.counters = Counters()

    # -- inputs ----------------------------------------------------------------------------------

    def _advance(self, t_ns: int) -> None:
        self.now_ns = max(self.now_ns, t_ns)

    def on_fix(self, fix: GnssFix) -> None:
        if self.pose.add_fix(fix):
            self._advance(fix.stamp_ns)
            if self.pending_obs:
                pending, self.pending_obs = self.pending_obs, []
                for o in pending:
                    self._place_and_track(o)

    def on_speed(self, msg: VehicleSpeed) -> None:
        self.pose.add_speed(msg.stamp_ns, msg.speed_mps, msg.yaw_rate_rps)
        self._advance(msg.stamp_ns)

    def on_time(self, msg: TimeStatus) -> None:
        self.synced = msg.synced

    def on_observation(self, obs: Observation) -> None:
        problem = _invalid(obs)
        if problem:
            self.counters.rejected += 1
            self.health.error("observation_rejected", f"{obs.source} seq={obs.seq}: {problem}")
            log.warning("observation rejected source=%s seq=%d: %s", obs.source, obs.seq, problem)
            return
        self._advance(obs.stamp_ns)
        track = self._place_and_track(obs) if self.pose.ready else None
        if track is None and not self.pose.ready:
            if len(self.pending_obs) >= MAX_PENDING_OBS:
                self.pending_obs.pop(0)
                self.health.error("observation_overflow", "no GNSS fix yet; oldest waiting observation dropped")
            self.pending_obs.append(obs)
        self._maybe_alert_new(obs, track)

    def _place_and_track(self, obs: Observation) -> Track | None:
        pose = self.pose.pose_at(obs.stamp_ns)
        if pose is None:
            return None
        return self.assoc.assign(place(obs, pose))

    # -- alerts ----------------------------------------------------------------------------------

    def _maybe_alert_new(self, obs: Observation, track: Track | None) -> None:
        sev = observation_severity(
            obs.severity_fhwa, obs.score_class, obs.depth_max_m, obs.width_m, obs.depth_kind == "metric"
        )
        speed = self.pose.latest_speed()
        age_s = min(2.0, max(0.0, (self.now_ns - obs.stamp_ns) / 1e9))  # data time: the drive's own clock
        spec = new_pothole_alert(
            obs.position_m[0],
            obs.position_m[1],
            speed * age_s,
            sev,
            obs.confidence,
            speed_mps=speed,
            min_severity=self.cfg.alert_min_severity,
            min_confidence=self.cfg.alert_min_confidence,
            path_half_width_m=self.cfg.path_half_width_m,
        )
        if spec is None:
            return
        rank = SEVERITY_RANK[spec.severity]
        key = (obs.pipeline, obs.track_id)
        if track is not None:
            if track.known_uuid is not None or rank <= track.alerted_severity:
                return
            track.alerted_severity = rank
        elif rank <= self._alerted_keys.get(key, -1):
            return
        self._alerted_keys[key] = rank
        placed = track.newest if track is not None else None
        self._emit(spec, placed.newest_sensor_stamp_ns if placed else _newest(obs), placed)

    def _emit(
        self,
        spec: AlertSpec,
        sensor_stamp_ns: int | None,
        placed: PlacedObservation | None = None,
        latlon: tuple[float, float] | None = None,
    ) -> None:
        if placed is not None and self.pose.frame is not None:
            la, lo, _ = self.pose.frame.to_wgs84(placed.east_m, placed.north_m)
            latlon = (la, lo)
        msg = Alert(
            stamp_ns=time.time_ns(),
            recv_mono_ns=time.monotonic_ns(),
            seq=self._alert_seq,
            source=self.source,
            clock="host",
            kind=spec.kind,  # type: ignore[arg-type]
            distance_m=round(spec.distance_m, 3),
            time_to_reach_s=spec.time_to_reach_s,
            severity=spec.severity,
            lateral_offset_m=round(spec.lateral_offset_m, 3),
            uuid=spec.uuid,
            lat_deg=latlon[0] if latlon else None,
            lon_deg=latlon[1] if latlon else None,
            newest_sensor_stamp_ns=sensor_stamp_ns,
        )
        self._alert_seq += 1
        self.counters.alerts += 1
        self.publish_alert(msg)
        self.health.output("alert")
        log.info(
            "alert kind=%s distance_m=%.1f severity=%s lateral_m=%.2f uuid=%s",
            spec.kind,
            spec.distance_m,
            spec.severity,
            spec.lateral_offset_m,
            spec.uuid,
        )

    # -- the periodic work -------------------------------------------------------------------------

    def tick(self) -> None:
        """Finalise passed tracks, account known potholes (alerts, not seen), drive track, retries."""
        self._retry_pending()
        pose = self.pose.pose_at(self.now_ns) if self.pose.ready else None
        if pose is None:
            return
        late_ns = int(self.cfg.late_observation_s * 1e9)
        done: list[int] = []
        for t in self.assoc.tracks.values():
            if pose.to_vehicle(t.east_m, t.north_m)[0] >= -self.cfg.pass_margin_m or not self._fixes_cover(t):
                continue
            if t.passed_ns is None:
                t.passed_ns = self.now_ns
            # open a while longer: an observation of it can still be on its way (a service lagging its sensors
            # publishes what it saw seconds ago); it joins this track instead of opening a duplicate record
            if self.now_ns - t.passed_ns >= late_ns:
                done.append(t.id)
        for tid in done:
            self._finalise(self.assoc.pop(tid))
        self._refresh_known(pose.east_m, pose.north_m)
        for k in list(self.known.values()):
            x, y = pose.to_vehicle(k.east_m, k.north_m)
            if self.cfg.view_min_x_m <= x <= self.cfg.view_max_x_m and abs(y) <= self.cfg.view_half_width_m:
                k.in_view = True
            if not k.alerted and k.pothole.status == "active":
                spec = known_pothole_alert(
                    pose,
                    k.east_m,
                    k.north_m,
                    k.pothole.severity_fhwa,
                    k.pothole.uuid,
                    horizon_s=self.cfg.alert_horizon_s,
                    min_severity=self.cfg.alert_min_severity,
                    path_half_width_m=self.cfg.path_half_width_m,
                )
                if spec is not None:
                    k.alerted = True
                    self._emit(spec, None, latlon=(k.pothole.lat_deg, k.pothole.lon_deg))
            if x < -(self.cfg.pass_margin_m + self.cfg.gate_m + 1.0):
                if k.passed_ns is None:
                    k.passed_ns = self.now_ns
                if self.now_ns - k.passed_ns < late_ns:
                    continue  # the tracks that may claim it are held open as long (late observations)
                if k.in_view and k.pothole.uuid not in self.claimed and not self._open_track_near(k):
                    self._not_seen(k)
                k.in_view = False
                k.alerted = False
                k.passed_ns = None
        if self.now_ns - self._last_track_point_ns >= int(self.cfg.drive_track_period_s * 1e9) and self.pose.frame:
            la, lo, _ = self.pose.frame.to_wgs84(pose.east_m, pose.north_m)
            self._track_points.append((self.now_ns, la, lo))
            self._last_track_point_ns = self.now_ns
            if len(self._track_points) >= DRIVE_TRACK_FLUSH_POINTS:
                self._flush_drive_track()

    def _fixes_cover(self, t: Track) -> bool:
        """A fix at or after the track's newest observation has come (so it is placed between fixes), or none
        will in time: no fix for max_fix_gap_s of data time past it (an outage: dead reckoning it is)."""
        newest = max(m.obs.stamp_ns for m in t.members)
        last_fix = self.pose.newest_fix_ns
        return (last_fix is not None and last_fix >= newest) or self.now_ns - newest > int(self.cfg.max_fix_gap_s * 1e9)

    def flush(self) -> None:
        """At stop: every open track is final, the drive track is written, pending writes tried once more."""
        for tid in list(self.assoc.tracks):
            self._finalise(self.assoc.pop(tid))
        for k in self.known.values():  # passed, still waiting out the late window: decided now
            if k.passed_ns is not None and k.in_view and k.pothole.uuid not in self.claimed:
                self._not_seen(k)
                k.passed_ns = None
        self._flush_drive_track()
        for w in self.pending_writes:
            w.last_try_mono = 0.0
        self._retry_pending()

    def _open_track_near(self, k: _Known) -> bool:
        return any(
            math.hypot(t.east_m - k.east_m, t.north_m - k.north_m) <= self.cfg.gate_m
            for t in self.assoc.tracks.values()
        )

    def _refresh_known(self, e: float, n: float) -> None:
        moved = self._known_centre is None or math.hypot(e - self._known_centre[0], n - self._known_centre[1]) > 50
        if not moved and self.now_ns - self._known_refreshed_ns < int(KNOWN_REFRESH_S * 1e9):
            return
        assert self.pose.frame is not None
        la, lo, _ = self.pose.frame.to_wgs84(e, n)
        radius = max(200.0, self.pose.latest_speed() * self.cfg.alert_horizon_s * 2)
        try:
            near = self.queue.nearby(la, lo, radius)
        except QueueError as exc:
            self.health.error("queue", str(exc))
            return
        fresh: dict[str, _Known] = {}
        for p in near:
            ke, kn, _ = self.pose.frame.to_enu(p.lat_deg, p.lon_deg)
            old = self.known.get(p.uuid)
            fresh[p.uuid] = _Known(p, ke, kn, old.in_view, old.alerted, old.passed_ns) if old else _Known(p, ke, kn)
        self.known = fresh
        self._known_refreshed_ns, self._known_centre = self.now_ns, (e, n)

    # -- writing -----------------------------------------------------------------------------------

    def _provenance(self, pipelines: list[str], clocks: set[str], georef: str) -> Provenance:
        synced = self.synced if self.synced is not None else clocks <= {"gnss", "pps"}
        return Provenance(
            self.prov.software_version,
            self.prov.config_hash,
            self.prov.calibration_hash,
            self.prov.model_hash,
            pipelines,
            ",".join(sorted(clocks)),
            bool(synced),
            georef,
        )

    def _match_known(self, f: Fused) -> _Known | None:
        best: tuple[float, _Known] | None = None
        for k in self.known.values():
            if k.pothole.uuid in self.claimed:
                continue
            d = math.hypot(k.east_m - f.east_m, k.north_m - f.north_m)
            if d <= min(self.cfg.gate_m, 3 * math.hypot(f.sigma_m, k.pothole.position_sigma_m)) and (
                best is None or d < best[0]
            ):
                best = (d, k)
        return best[1] if best else None

    def _replaced(self, track: Track) -> Track:
        """The track with every member placed again with the pose known now: an observation is placed on
        arrival, often just ahead of the newest fix (dead reckoning); by the time its track is final the
        fixes around its stamp have come, so it is interpolated between them."""
        out = Track(track.id, alerted_severity=track.alerted_severity, known_uuid=track.known_uuid)
        for m in track.members:
            pose = self.pose.pose_at(m.obs.stamp_ns)
            out.add(place(m.obs, pose) if pose is not None else m)
        return out

    def _finalise(self, track: Track) -> None:
        assert self.pose.frame is not None
        if track.members and all(m.obs.status != "final" and m.obs.method in PREVIEW_METHODS for m in track.members):
            # previews of a geometric measurement whose final pass never confirmed it (the pipeline rejected
            # it at close range): nothing to store
            self.counters.extra["unconfirmed_previews"] = self.counters.extra.get("unconfirmed_previews", 0) + 1
            log.debug("track %d dropped: %d provisional observations, no final one", track.id, len(track.members))
            return
        track = self._replaced(track)
        self.counters.placed_dead_reckoning += sum(1 for m in track.members if m.georef == "dead_reckoning")
        pose_sigma = max(m.sigma_m for m in track.members) if track.members else self.cfg.gnss_sigma_m
        pose_sigma = math.sqrt(max(0.0, pose_sigma**2 - track.rel_sigma_m**2))
        f = fuse(track, pose_sigma)
        lat, lon, _ = self.pose.frame.to_wgs84(f.east_m, f.north_m)
        if not self.known or self._known_centre is None:
            self._refresh_known(f.east_m, f.north_m)
        known = self._match_known(f)
        sigma = f.sigma_m
        if known is not None:
            self.claimed.add(known.pothole.uuid)
            old = known.pothole
            lat, lon, sigma = merge_position(old.lat_deg, old.lon_deg, old.position_sigma_m, lat, lon, sigma)
        rec = PotholeRecord(
            lat_deg=lat,
            lon_deg=lon,
            position_sigma_m=sigma,
            first_seen_ns=f.first_seen_ns,
            last_seen_ns=f.last_seen_ns,
            observations=f.observations,
            pipelines=f.pipelines,
            drive_id=self.drive_id,
            uuid=known.pothole.uuid if known else None,
            depth_max_m=f.depth_max_m,
            depth_mean_m=f.depth_mean_m,
            area_m2=f.area_m2,
            volume_m3=f.volume_m3,
            length_m=f.length_m,
            width_m=f.width_m,
            severity_fhwa=f.severity_fhwa,
            severity_astm=f.severity_astm,
            score=f.score,
            outline_enu_m=[[round(float(e - f.east_m), 3), round(float(n - f.north_m), 3)] for e, n in track.hull],
        )
        if known is not None:  # a field this pass did not measure keeps its stored value
            for name in MEASUREMENT_FIELDS:
                if getattr(rec, name) is None:
                    setattr(rec, name, getattr(known.pothole, name))
        rows = []
        for m in track.members:
            la, lo, _ = self.pose.frame.to_wgs84(m.east_m, m.north_m)
            o = m.obs
            rows.append(
                ObservationRow(
                    o.stamp_ns,
                    o.pipeline,
                    o.method,
                    o.status,
                    o.track_id,
                    la,
                    lo,
                    m.sigma_m,
                    m.georef,
                    o.depth_max_m,
                    o.area_m2,
                    o.volume_m3,
                    o.severity_fhwa,
                    o.confidence,
                    o.coverage,
                    o.clock,
                )
            )
        evidence = next((m.obs.evidence_jpeg for m in reversed(track.members) if m.obs.evidence_jpeg), None)
        prov = self._provenance(f.pipelines, {m.obs.clock for m in track.members}, f.georef)

        def attempt() -> None:
            r = self.queue.write(rec, rows, prov, evidence)
            rec.uuid = r.uuid
            kind = "stored" if r.created else "updated"
            if r.created:
                self.counters.stored += 1
            else:
                self.counters.updated += 1
            log.info(
                "%s uuid=%s revision=%d observations=%d severity=%s georef=%s evidence=%s",
                kind,
                r.uuid,
                r.revision,
                f.observations,
                rec.severity_fhwa,
                f.georef,
                r.evidence_stored,
            )
            self._publish_pothole(rec, r.uuid, kind, f)

        self._try_write(f"record of track {track.id}", attempt)

    def _not_seen(self, k: _Known) -> None:
        uuid = k.pothole.uuid
        prov = self._provenance([], set(), "gnss")

        def attempt() -> None:
            r = self.queue.record_not_seen(uuid, self.now_ns, self.drive_id, self.cfg.repaired_after_passes, prov)
            self.counters.not_seen += 1
            log.info("not seen uuid=%s revision=%d status=%s", uuid, r.revision, r.status)

        self.claimed.add(uuid)
        self._try_write(f"not-seen pass of {uuid}", attempt)

    def _flush_drive_track(self) -> None:
        if not self._track_points:
            return
        track = DriveTrack(self.drive_id, self._track_points, self.cfg.view_half_width_m)
        self._track_points = [self._track_points[-1]]  # the next stretch continues from here

        def attempt() -> None:
            self.queue.add_drive_track(track)

        self._try_write("drive track", attempt)

    def _try_write(self, describe: str, attempt: Callable[[], None]) -> None:
        w = _PendingWrite(describe, attempt)
        if not self._run_write(w):
            self.pending_writes.append(w)
            self.counters.pending_writes = len(self.pending_writes)

    def _run_write(self, w: _PendingWrite) -> bool:
        w.last_try_mono = time.monotonic()
        try:
            w.attempt()
            return True
        except QueueFullError as exc:
            self.health.error("queue_full", f"{w.describe} kept in memory, will retry: {exc}")
            self.health.set_state("degraded", "queue full")
            log.error(
                "queue full: %s kept in memory (%d waiting), retrying every %.0f s: %s",
                w.describe,
                len(self.pending_writes) + 1,
                RETRY_S,
                exc,
            )
        except QueueError as exc:
            self.health.error("queue", f"{w.describe}: {exc}")
            log.error("queue write failed: %s kept in memory: %s", w.describe, exc)
        return False

    def _retry_pending(self) -> None:
        if not self.pending_writes:
            return
        now = time.monotonic()
        still: list[_PendingWrite] = []
        for w in self.pending_writes:
            if still or now - w.last_try_mono < RETRY_S or not self._run_write(w):
                still.append(w)
        self.pending_writes = still
        self.counters.pending_writes = len(still)
        if not still:
            self.health.set_state("ok", "queue writable")
            log.info("queue writable again: every waiting write stored")

    def _publish_pothole(self, rec: PotholeRecord, uuid: str, kind: str, f: Fused) -> None:
        msg = Pothole(
            stamp_ns=f.last_seen_ns,
            recv_mono_ns=time.monotonic_ns(),
            seq=self._pothole_seq,
            source=self.source,
            uuid=uuid,
            lat_deg=rec.lat_deg,
            lon_deg=rec.lon_deg,
            position_sigma_m=rec.position_sigma_m,
            status=kind,  # type: ignore[arg-type]
            depth_max_m=rec.depth_max_m,
            depth_mean_m=rec.depth_mean_m,
            area_m2=rec.area_m2,
            volume_m3=rec.volume_m3,
            length_m=rec.length_m,
            width_m=rec.width_m,
            severity_fhwa=rec.severity_fhwa,
            severity_astm=rec.severity_astm,
            observations=f.observations,
            pipelines=f.pipelines,
            first_seen_ns=f.first_seen_ns,
            last_seen_ns=f.last_seen_ns,
        )
        self._pothole_seq += 1
        self.publish_pothole(msg)
        self.health.output("pothole")


def _newest(obs: Observation) -> int:
    stamps = [s for s in (obs.newest_sweep_stamp_ns, obs.newest_frame_stamp_ns) if s is not None]
    return max(stamps) if stamps else obs.stamp_ns


def _invalid(obs: Observation) -> str:
    if not all(math.isfinite(v) for v in obs.position_m):
        return f"position_m {obs.position_m} is not finite"
    if not math.isfinite(obs.position_sigma_m) or obs.position_sigma_m < 0:
        return f"position_sigma_m {obs.position_sigma_m} is not a finite non-negative number"
    if obs.outline_m.shape and (len(obs.outline_m.shape) != 2 or obs.outline_m.shape[1] != 2):
        return f"outline_m has shape {obs.outline_m.shape}, (K, 2) expected"
    return ""
