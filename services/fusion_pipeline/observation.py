"""Building the Observation messages of the fusion pipeline (vehicle frame at the newest sweep's time)."""

from __future__ import annotations

import numpy as np

from edge.messages import Array, Clock, Observation
from services.fusion_pipeline.detect import Candidate
from services.fusion_pipeline.egomotion import inverse

BOX_BONUS = 0.15


def confidence(c: Candidate) -> float:
    """0..1 from the depth's signal-to-noise, the coverage and detector confirmation."""
    d = c.det
    snr = d.m.depth_max_m / max(d.sigma_cell_m, 0.001)
    base = min(0.75, 0.25 + 0.05 * snr) * (0.5 + 0.5 * min(1.0, d.coverage))
    if c.status != "final":
        base *= 0.85
    if c.box_support:
        base += BOX_BONUS
    return float(round(min(1.0, base), 3))


def build(
    c: Candidate,
    *,
    pose_ref: tuple[float, float, float],
    stamp_ns: int,
    mono_ns: int,
    seq: int,
    source: str,
    clock: Clock,
    sweep_stamp_ns: int,
    frame_stamp_ns: int | None = None,
    evidence: bytes | None = None,
) -> Observation:
    """The observation of a candidate; positions in the vehicle frame at ``pose_ref`` (the pose at stamp_ns)."""
    m = c.det.m
    vx, vy = inverse(pose_ref, np.array([c.x]), np.array([c.y]))
    ol = c.det.outline
    ox, oy = inverse(pose_ref, ol[:, 0], ol[:, 1]) if ol.size else (np.zeros(0), np.zeros(0))
    outline = np.column_stack([ox, oy]).astype(np.float32)
    method = "profile+box" if c.box_support else "profile"
    return Observation(
        stamp_ns=stamp_ns,
        recv_mono_ns=mono_ns,
        seq=seq,
        source=source,
        clock=clock,
        pipeline="fusion",
        track_id=c.track_id,
        status="final" if c.status == "final" else "provisional",
        method=method,
        position_m=(float(vx[0]), float(vy[0]), 0.0),
        position_sigma_m=float(round(0.05 + 0.1 * (1.0 - min(1.0, c.det.coverage)), 3)),
        outline_m=Array.from_numpy(outline),
        depth_max_m=float(m.depth_max_m),
        depth_mean_m=float(m.depth_mean_m),
        area_m2=float(m.area_m2),
        volume_m3=float(m.volume_m3),
        length_m=float(m.length_m),
        width_m=float(m.width_m),
        severity_fhwa=m.severity_fhwa,
        severity_astm=m.severity_astm,
        confidence=confidence(c),
        coverage=float(round(c.det.coverage, 3)),
        evidence_jpeg=evidence,
        newest_sweep_stamp_ns=sweep_stamp_ns,
        newest_frame_stamp_ns=frame_stamp_ns,
    )
