"""The tracker's state machine: pose, open tracks, alerts; it coordinates the known potholes, the record
builder and the pending writes.

No bus here: the process loop (services/tracker.py) feeds messages in and hands publish callbacks over,
so this runs the same under a test. "Now" is data time: the newest stamp seen (fix, speed, observation),
so a replay at any rate behaves as the drive did. The parts: services/tracking/known.py (the stored potholes
around, their "known" alerts and "not seen" passes), services/tracking/record.py (a finished track -> the
record, pure), services/tracking/pending.py (writes kept in memory while the queue cannot take them),
services/tracking/coverage.py (the pipelines' coverage watermarks: a pass is decided only behind all of them).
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
from edge.messages import Alert, Coverage, GnssFix, Observation, Pothole, TimeStatus, VehicleSpeed
from edge.queue import DriveTrack, Queue
from services.tracking.alerts import AlertSpec, new_pothole_alert
from services.tracking.associate import Associator, Track
from services.tracking.coverage import CoverageWatermarks
from services.tracking.fuse import SEVERITY_RANK, observation_severity
from services.tracking.georef import PlacedObservation, place
from services.tracking.known import KnownAlert, KnownPotholes
from services.tracking.pending import PendingWrites
from services.tracking.pose import PoseEstimator
from services.tracking.record import (
    ProvenanceBase,
    TrackRecord,
    build_record,
    fuse_track,
    provenance,
    unconfirmed_previews,
)

__all__ = ["ProvenanceBase", "TrackerEngine"]

log = logging.getLogger("services.tracker")

MAX_PENDING_OBS = 10_000
DRIVE_TRACK_FLUSH_POINTS = 30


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
    """The tracker of one drive: messages in (on_*), tick() every so often, flush() at stop."""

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
        self.writes = PendingWrites(self.health)
        self.known = KnownPotholes(tcfg, queue, self.health)
        self.coverage = CoverageWatermarks(tcfg.coverage_timeout_s)
        self._newest_observation_seq: dict[str, int] = {}  # per pipeline, of those received (rejected ones too)
        self._held_coverage: dict[str, list[Coverage]] = {}  # watermarks waiting for the observations they cover
        self._status = ""  # the degraded reason health was last given ("" when ok)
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

    def on_coverage(self, msg: Coverage) -> None:
        """A pipeline's watermark. It vouches for the observations its pipeline had published when it sent it, up
        to ``msg.last_observation_seq``, and Zenoh does not keep the order of two keys: it is held until that
        observation (or a later one) has come. A tracker started late sees only later ones: no wait for the past."""
        self._held_coverage.setdefault(msg.pipeline, []).append(msg)
        self._apply_coverage(msg.pipeline)

    def _apply_coverage(self, pipeline: str) -> None:
        held = self._held_coverage.get(pipeline)
        newest = self._newest_observation_seq.get(pipeline, -1)
        while held and held[0].last_observation_seq <= newest:
            self.coverage.update(pipeline, held.pop(0).stamp_ns)

    def on_observation(self, obs: Observation) -> None:
        try:
            self._track(obs)
        finally:  # rejected or not, it has come: the watermarks held for it apply (after it is tracked)
            self._newest_observation_seq[obs.pipeline] = max(
                self._newest_observation_seq.get(obs.pipeline, -1), obs.seq
            )
            if self._held_coverage.get(obs.pipeline):
                self._apply_coverage(obs.pipeline)

    def _track(self, obs: Observation) -> None:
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
        try:
            self._tick()
        finally:
            self._update_health()

    def _tick(self) -> None:
        self._retry_writes()
        pose = self.pose.pose_at(self.now_ns) if self.pose.ready else None
        if pose is None:
            return
        self._watch_coverage()
        done: list[int] = []
        for t in self.assoc.tracks.values():
            x = pose.to_vehicle(t.east_m, t.north_m)[0]
            if x >= -self.cfg.pass_margin_m or not self._fixes_cover(t):
                continue
            if t.passed_ns is None:  # when it went past the margin, not when this tick noticed
                t.passed_ns = pose.passed_at(-x - self.cfg.pass_margin_m)
            # open a while longer: an observation of it can still be on its way (a service lagging its sensors
            # publishes what it saw seconds ago); it joins this track instead of opening a duplicate record
            if self._decidable(t.passed_ns):
                done.append(t.id)
        for tid in done:
            self._finalise(self.assoc.pop(tid))
        assert self.pose.frame is not None
        self.known.refresh(self.pose.frame, pose.east_m, pose.north_m, self.now_ns, self.pose.latest_speed())
        for d in self.known.step(pose, self.now_ns, self._decidable, self._open_track_near):
            if isinstance(d, KnownAlert):
                self._emit(d.spec, None, latlon=d.latlon)
            else:
                self._not_seen(d.uuid)
        if self.now_ns - self._last_track_point_ns >= int(self.cfg.drive_track_period_s * 1e9) and self.pose.frame:
            la, lo, _ = self.pose.frame.to_wgs84(pose.east_m, pose.north_m)
            self._track_points.append((self.now_ns, la, lo))
            self._last_track_point_ns = self.now_ns
            if len(self._track_points) >= DRIVE_TRACK_FLUSH_POINTS:
                self._flush_drive_track()

    def _decidable(self, passed_ns: int) -> bool:
        """Whether a pass at ``passed_ns`` (data time) may be decided now: it has been passed for
        late_observation_s (observations of a pipeline without watermarks still on their way), and every running
        pipeline's coverage watermark is at or past it (its final observations of that road are all in)."""
        late_ns = int(self.cfg.late_observation_s * 1e9)
        return self.now_ns - passed_ns >= late_ns and self.coverage.covers(passed_ns, self.now_ns)

    def _watch_coverage(self) -> None:
        """Log and count the pipelines given up on (watermark more than coverage_timeout_s behind) or caught up."""
        for tr in self.coverage.transitions(self.now_ns):
            if tr.stale:
                self.counters.extra["coverage_timeouts"] = self.counters.extra.get("coverage_timeouts", 0) + 1
                what = f"{tr.pipeline} {tr.behind_s:.1f} s behind (coverage_timeout_s {self.cfg.coverage_timeout_s:g})"
                self.health.error("coverage_timeout", f"{what}: no longer waited for")
                log.warning("coverage of %s: no longer waited for, tracks close without it", what)
            else:
                log.info("coverage of %s caught up (%.1f s behind): waited for again", tr.pipeline, tr.behind_s)

    def _update_health(self) -> None:
        """Health degraded while the queue is full or a pipeline's coverage is given up on; ok once neither."""
        reasons = [r for r in ("queue full" if self.writes.full else "", self.coverage.stale_report(self.now_ns)) if r]
        status = "; ".join(reasons)
        if status != self._status:
            self.health.set_state("degraded" if status else "ok", status or "tracking")
            self._status = status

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
        for d in self.known.undecided():  # passed, still waiting out the late window: decided now
            self._not_seen(d.uuid)
        self._flush_drive_track()
        self.writes.retry_now()
        self.counters.pending_writes = len(self.writes)
        self._update_health()

    def _open_track_near(self, e: float, n: float) -> bool:
        return any(math.hypot(t.east_m - e, t.north_m - n) <= self.cfg.gate_m for t in self.assoc.tracks.values())

    # -- writing -----------------------------------------------------------------------------------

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
        """A passed track: its record built (matched to a known pothole, if one) and written."""
        frame = self.pose.frame
        assert frame is not None
        if unconfirmed_previews(track):
            self.counters.extra["unconfirmed_previews"] = self.counters.extra.get("unconfirmed_previews", 0) + 1
            log.debug("track %d dropped: %d provisional observations, no final one", track.id, len(track.members))
            return
        track = self._replaced(track)
        self.counters.placed_dead_reckoning += sum(1 for m in track.members if m.georef == "dead_reckoning")
        f = fuse_track(track, self.cfg.gnss_sigma_m)
        self.known.refresh_if_unread(frame, f.east_m, f.north_m, self.now_ns, self.pose.latest_speed())
        known = self.known.claim_match(f)
        built = build_record(track, f, frame, known, drive_id=self.drive_id, base=self.prov, synced=self.synced)
        self._submit(f"record of track {track.id}", lambda: self._write_record(built))

    def _write_record(self, built: TrackRecord) -> None:
        rec, f = built.record, built.fused
        r = self.queue.write(rec, built.rows, built.provenance, built.evidence)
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
        self._publish_pothole(built, r.uuid, kind)

    def _not_seen(self, uuid: str) -> None:
        prov = provenance(self.prov, [], set(), "gnss", self.synced)

        def attempt() -> None:
            r = self.queue.record_not_seen(uuid, self.now_ns, self.drive_id, self.cfg.repaired_after_passes, prov)
            self.counters.not_seen += 1
            log.info("not seen uuid=%s revision=%d status=%s", uuid, r.revision, r.status)

        self._submit(f"not-seen pass of {uuid}", attempt)

    def _flush_drive_track(self) -> None:
        if not self._track_points:
            return
        track = DriveTrack(self.drive_id, self._track_points, self.cfg.view_half_width_m)
        self._track_points = [self._track_points[-1]]  # the next stretch continues from here

        def attempt() -> None:
            self.queue.add_drive_track(track)

        self._submit("drive track", attempt)

    def _submit(self, describe: str, attempt: Callable[[], None]) -> None:
        self.writes.submit(describe, attempt)
        self.counters.pending_writes = len(self.writes)

    def _retry_writes(self) -> None:
        self.writes.retry()
        self.counters.pending_writes = len(self.writes)

    def _publish_pothole(self, built: TrackRecord, uuid: str, kind: str) -> None:
        rec, f = built.record, built.fused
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
