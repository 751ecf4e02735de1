"""The pure record builder (services/tracking/record.py): a finished track -> the record, rows, evidence and
provenance the queue stores, with and without a matched stored pothole; which tracks are previews only."""

from __future__ import annotations

import math
from dataclasses import replace

import msgspec
from tracker_sim import FRAME, observation

from edge.queue.store import StoredPothole
from services.tracking.associate import Track
from services.tracking.georef import place
from services.tracking.pose import Pose
from services.tracking.record import ProvenanceBase, build_record, fuse_track, unconfirmed_previews

S = 1_000_000_000
BASE = ProvenanceBase("1.2.3", "cfg", "cal", "model")
HOLE = (0.5, 30.0)  # ENU of the pothole


def _track(statuses: tuple[str, ...] = ("provisional", "provisional", "final"), clock: str = "gnss") -> Track:
    """One pothole seen from 15, 10 and 5 m (the vehicle driving north on e = 0), pose sigma 0.3 m."""
    t = Track(1)
    for i, (status, back) in enumerate(zip(statuses, (15.0, 10.0, 5.0), strict=False)):
        vn = HOLE[1] - back
        o = observation(i * S, vn, HOLE, status=status, depth=0.04 + 0.01 * i, seq=i)
        o = msgspec.structs.replace(o, clock=clock, evidence_jpeg=b"jpeg-%d" % i if i < 2 else None)
        t.add(place(o, Pose(i * S, 0.0, vn, 0.0, 13.4, 0.3, "gnss")))
    return t


def _stored(**kw: object) -> StoredPothole:
    lat, lon, _ = FRAME.to_wgs84(HOLE[0] + 0.2, HOLE[1])
    p = StoredPothole(
        uuid="2b1f1a52-0000-4000-8000-000000000001",
        revision=3,
        created_ns=0,
        updated_ns=0,
        first_seen_ns=0,
        last_seen_ns=0,
        lat_deg=lat,
        lon_deg=lon,
        position_sigma_m=0.3,
        depth_max_m=0.05,
        depth_mean_m=0.02,
        area_m2=0.1,
        volume_m3=0.003,
        length_m=0.4,
        width_m=0.4,
        severity_fhwa="moderate",
        severity_astm="M",
        score=0.7,
        observations=10,
        passes_seen=2,
        passes_not_seen=0,
        not_seen_streak=0,
        status="active",
        pipelines=["fusion"],
        outline_enu_m=[],
        drive_id="earlier",
    )
    return replace(p, **kw)  # type: ignore[arg-type]


def test_a_new_pothole_record_is_the_fused_track_placed_on_the_map() -> None:
    track = _track()
    f = fuse_track(track, 0.5)
    b = build_record(track, f, FRAME, None, drive_id="d1", base=BASE, synced=None)
    rec = b.record
    lat, lon, _ = FRAME.to_wgs84(f.east_m, f.north_m)
    assert (rec.lat_deg, rec.lon_deg, rec.position_sigma_m) == (lat, lon, f.sigma_m)
    assert math.hypot(f.east_m - HOLE[0], f.north_m - HOLE[1]) < 0.05
    assert rec.uuid is None and rec.drive_id == "d1" and rec.observations == 3 and rec.pipelines == ["fusion"]
    assert (rec.first_seen_ns, rec.last_seen_ns) == (0, 2 * S)
    assert rec.depth_max_m == f.depth_max_m is not None and rec.volume_m3 is None  # no member measured a volume
    # the outline is the track's hull about the record's centre: a 0.2 m circle
    assert len(rec.outline_enu_m) == 12 and all(abs(math.hypot(e, n) - 0.2) < 0.02 for e, n in rec.outline_enu_m)
    # one row per member, each at its own placed position; the newest member's evidence
    assert [r.status for r in b.rows] == ["provisional", "provisional", "final"]
    for r, m in zip(b.rows, track.members, strict=True):
        assert (r.lat_deg, r.lon_deg) == FRAME.to_wgs84(m.east_m, m.north_m)[:2] and r.position_sigma_m == m.sigma_m
    assert b.evidence == b"jpeg-1"
    p = b.provenance
    assert (p.software_version, p.config_hash, p.calibration_hash, p.model_hash) == ("1.2.3", "cfg", "cal", "model")
    assert p.pipelines == ["fusion"] and p.clock == "gnss" and p.clock_synced is True and p.georef == "gnss"


def test_the_pose_sigma_common_to_the_pass_is_not_averaged_away() -> None:
    track = _track()
    f = fuse_track(track, 0.5)
    worst = max(m.sigma_m for m in track.members)
    assert f.sigma_m == math.hypot(track.rel_sigma_m, math.sqrt(worst**2 - track.rel_sigma_m**2))


def test_a_match_takes_the_stored_uuid_merges_the_position_and_keeps_unmeasured_fields() -> None:
    track = _track()
    f = fuse_track(track, 0.5)
    known = _stored()
    new = build_record(track, f, FRAME, None, drive_id="d2", base=BASE, synced=None).record
    rec = build_record(track, f, FRAME, known, drive_id="d2", base=BASE, synced=None).record
    assert rec.uuid == known.uuid and rec.drive_id == "d2"
    assert rec.position_sigma_m < min(new.position_sigma_m, known.position_sigma_m)  # two independent passes
    assert min(new.lon_deg, known.lon_deg) < rec.lon_deg < max(new.lon_deg, known.lon_deg)
    assert rec.volume_m3 == known.volume_m3  # not measured on this pass: the stored value stays
    assert rec.depth_max_m == new.depth_max_m != known.depth_max_m  # measured: this pass's value


def test_the_builder_is_pure() -> None:
    track = _track()
    f = fuse_track(track, 0.5)
    hull = track.hull.copy()
    a = build_record(track, f, FRAME, _stored(), drive_id="d", base=BASE, synced=None)
    b = build_record(track, f, FRAME, _stored(), drive_id="d", base=BASE, synced=None)
    assert a == b and (track.hull == hull).all() and len(track.members) == 3


def test_provenance_synced_follows_the_time_status_else_the_clocks() -> None:
    f = fuse_track(_track(clock="host"), 0.5)
    host = build_record(_track(clock="host"), f, FRAME, None, drive_id="d", base=BASE, synced=None).provenance
    assert host.clock == "host" and host.clock_synced is False
    told = build_record(_track(clock="host"), f, FRAME, None, drive_id="d", base=BASE, synced=True).provenance
    assert told.clock_synced is True
    gnss_not_synced = build_record(_track(), f, FRAME, None, drive_id="d", base=BASE, synced=False).provenance
    assert gnss_not_synced.clock_synced is False


def test_only_unconfirmed_geometric_previews_are_dropped() -> None:
    assert unconfirmed_previews(_track(("provisional", "provisional")))
    assert not unconfirmed_previews(_track(("provisional", "final")))
    assert not unconfirmed_previews(Track(3))
    cam = Track(4)
    o = msgspec.structs.replace(observation(0, 10.0, HOLE), method="camera-only")
    cam.add(place(o, Pose(0, 0.0, 10.0, 0.0, 13.4, 0.3, "gnss")))
    assert not unconfirmed_previews(cam)  # camera-only candidates stay provisional: they are stored
