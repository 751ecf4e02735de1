"""The record of a finished track: pure functions from a placed track to what the queue stores of it.

A finished track is fused (its measurements: services/tracking/fuse.py) and, when it matched a stored pothole, its
position merged with the stored one; the result is the PotholeRecord, one ObservationRow per member, the
evidence JPEG (the newest member's) and the provenance. No I/O, no clocks, no state: the same track always gives
the same record, so a replay of a drive writes what the drive wrote.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from edge.queue import ObservationRow, PotholeRecord, Provenance
from edge.queue.store import MEASUREMENT_FIELDS, StoredPothole
from services.tracking.associate import Track
from services.tracking.fuse import Fused, fuse, merge_position
from services.tracking.geodesy import LocalFrame

# methods whose provisional observations preview a final measurement of the same pipeline (the fusion
# profile chain measures every candidate again once it is passed); camera-only candidates stay provisional
PREVIEW_METHODS = frozenset({"profile", "profile+box"})


@dataclass
class ProvenanceBase:
    """The provenance every record of this tracker shares: the software, config, calibration and model."""

    software_version: str
    config_hash: str
    calibration_hash: str
    model_hash: str


@dataclass(frozen=True)
class TrackRecord:
    """Everything one finished track writes to the queue (``record.uuid`` is the matched stored pothole's)."""

    record: PotholeRecord
    rows: list[ObservationRow]
    provenance: Provenance
    evidence: bytes | None
    fused: Fused


def provenance(
    base: ProvenanceBase, pipelines: list[str], clocks: set[str], georef: str, synced: bool | None
) -> Provenance:
    """The provenance of a write; ``synced`` None (no time status heard) counts GNSS- or PPS-stamped input as synced."""
    ok = synced if synced is not None else clocks <= {"gnss", "pps"}
    return Provenance(
        base.software_version,
        base.config_hash,
        base.calibration_hash,
        base.model_hash,
        pipelines,
        ",".join(sorted(clocks)),
        bool(ok),
        georef,
    )


def unconfirmed_previews(track: Track) -> bool:
    """Only previews of a geometric measurement whose final pass never confirmed it (the pipeline rejected it at
    close range): nothing to store."""
    return bool(track.members) and all(
        m.obs.status != "final" and m.obs.method in PREVIEW_METHODS for m in track.members
    )


def fuse_track(track: Track, default_sigma_m: float) -> Fused:
    """The track's fused measurement; the position's sigma is the members' worst pose sigma less the part their
    relative scatter already accounts for (``default_sigma_m`` for a track without members)."""
    pose_sigma = max(m.sigma_m for m in track.members) if track.members else default_sigma_m
    pose_sigma = math.sqrt(max(0.0, pose_sigma**2 - track.rel_sigma_m**2))
    return fuse(track, pose_sigma)


def build_record(
    track: Track,
    f: Fused,
    frame: LocalFrame,
    known: StoredPothole | None,
    *,
    drive_id: str,
    base: ProvenanceBase,
    synced: bool | None,
) -> TrackRecord:
    """The queue's record of a finished track ``track`` fused as ``f``, placed with ``frame``; a match ``known``
    gives it its uuid, merges the positions and keeps the stored value of each field this pass did not measure."""
    lat, lon, _ = frame.to_wgs84(f.east_m, f.north_m)
    sigma = f.sigma_m
    if known is not None:
        lat, lon, sigma = merge_position(known.lat_deg, known.lon_deg, known.position_sigma_m, lat, lon, sigma)
    rec = PotholeRecord(
        lat_deg=lat,
        lon_deg=lon,
        position_sigma_m=sigma,
        first_seen_ns=f.first_seen_ns,
        last_seen_ns=f.last_seen_ns,
        observations=f.observations,
        pipelines=f.pipelines,
        drive_id=drive_id,
        uuid=known.uuid if known else None,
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
                setattr(rec, name, getattr(known, name))
    rows = []
    for m in track.members:
        la, lo, _ = frame.to_wgs84(m.east_m, m.north_m)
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
    prov = provenance(base, f.pipelines, {m.obs.clock for m in track.members}, f.georef, synced)
    return TrackRecord(rec, rows, prov, evidence, f)
