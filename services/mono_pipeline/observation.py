"""Tracks across frames and the Observations they publish.

Each frame's measurements are associated (nearest within gate_m, greedy) with the tracks predicted into the
current vehicle frame by the known motion, so one pothole is one track_id. A track is published "provisional"
(after min_hits) while it is still ahead and improving, and "final" once, when it leaves the view (its
predicted position is nearer than the camera sees) or is not seen for max_missed_frames. The measures
reported are those of the best measurement so far (nearest, cleanest road-plane fit).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from edge.messages import Array, Observation
from services.mono_pipeline.analyse import Measurement
from services.mono_pipeline.motion import PlanarMotion

Status = Literal["provisional", "final"]


@dataclass
class Track:
    track_id: int
    position_m: tuple[float, float]
    best: Measurement
    hits: int = 1
    missed: int = 0
    last_stamp_ns: int = 0
    newest_frame_stamp_ns: int = 0
    improved: bool = True
    published: bool = False
    depths: list[float] = field(default_factory=list)
    seen_position_m: tuple[float, float] = (0.0, 0.0)  # where it was at newest_frame_stamp_ns

    def __post_init__(self) -> None:
        self.seen_position_m = self.position_m


class TrackSet:
    def __init__(self, gate_m: float, min_hits: int, max_missed: int, final_x_m: float) -> None:
        self.gate_m = gate_m
        self.min_hits = min_hits
        self.max_missed = max_missed
        self.final_x_m = final_x_m
        self.tracks: list[Track] = []
        self._ids = itertools.count(1)

    def predict(self, motion: PlanarMotion) -> None:
        """Move every track into the new current vehicle frame."""
        for t in self.tracks:
            p = motion.to_current(np.array([[t.position_m[0], t.position_m[1], 0.0]]))[0]
            t.position_m = (float(p[0]), float(p[1]))

    def update(self, found: list[Measurement], stamp_ns: int) -> list[tuple[Track, Status]]:
        """Associate this frame's measurements; returns the tracks to publish now with their status."""
        pairs = sorted(
            ((float(np.hypot(t.position_m[0] - m.position_m[0], t.position_m[1] - m.position_m[1])), ti, mi)
             for ti, t in enumerate(self.tracks) for mi, m in enumerate(found)), key=lambda x: x[0])  # fmt: skip
        used_t: set[int] = set()
        used_m: set[int] = set()
        for d, ti, mi in pairs:
            if d > self.gate_m or ti in used_t or mi in used_m:
                continue
            used_t.add(ti)
            used_m.add(mi)
            t, m = self.tracks[ti], found[mi]
            t.hits += 1
            t.missed = 0
            t.position_m = m.position_m
            t.seen_position_m = m.position_m
            t.last_stamp_ns = stamp_ns
            t.newest_frame_stamp_ns = stamp_ns
            if m.depth_max_m is not None:
                t.depths.append(m.depth_max_m)
            t.improved = m.quality >= t.best.quality
            if t.improved:
                t.best = m
        for ti, t in enumerate(self.tracks):
            if ti not in used_t:
                t.missed += 1
                t.improved = False
        for mi, m in enumerate(found):
            if mi not in used_m:
                t = Track(next(self._ids), m.position_m, m, last_stamp_ns=stamp_ns, newest_frame_stamp_ns=stamp_ns)
                if m.depth_max_m is not None:
                    t.depths.append(m.depth_max_m)
                self.tracks.append(t)
        out: list[tuple[Track, Status]] = []
        keep: list[Track] = []
        for t in self.tracks:
            gone = t.position_m[0] < self.final_x_m or t.missed > self.max_missed
            if gone:
                if t.hits >= self.min_hits:
                    out.append((t, "final"))
                continue
            keep.append(t)
            if t.hits >= self.min_hits and t.missed == 0 and t.improved:
                out.append((t, "provisional"))
        self.tracks = keep
        return out

    def flush(self) -> list[tuple[Track, Status]]:
        """Every remaining track as final (the end of a drive)."""
        out: list[tuple[Track, Status]] = [(t, "final") for t in self.tracks if t.hits >= self.min_hits]
        self.tracks = []
        return out


def to_observation(t: Track, status: Status, *, seq: int, source: str, clock: str, recv_mono_ns: int,
                   method: str) -> Observation:  # fmt: skip
    m = t.best
    # where the track was at its newest frame (stamp_ns); the measures of its best frame
    pos = t.seen_position_m
    hits_conf = min(1.0, t.hits / 5.0)
    return Observation(
        stamp_ns=t.newest_frame_stamp_ns, recv_mono_ns=recv_mono_ns, seq=seq, source=source, clock=clock,  # type: ignore[arg-type]
        pipeline="mono", track_id=t.track_id, status=status, method=method,
        position_m=(pos[0], pos[1], 0.0), position_sigma_m=0.05 + 0.02 * max(pos[0], 0.0),
        outline_m=Array.from_numpy(m.outline_m.astype(np.float32) + np.array(pos, np.float32)
                                   - np.array(m.position_m, np.float32)),
        depth_kind=m.depth_kind, depth_max_m=m.depth_max_m, depth_mean_m=m.depth_mean_m, area_m2=m.area_m2,
        volume_m3=m.volume_m3, length_m=m.length_m, width_m=m.width_m, severity_fhwa=m.severity_fhwa,
        score=m.score, score_class=m.score_class, confidence=hits_conf, coverage=1.0,
        evidence_jpeg=m.evidence_jpeg, wireframe_nodes=Array.from_numpy(m.nodes_px.astype(np.float32)),
        wireframe_edges=Array.from_numpy(m.edges.astype(np.int32)), newest_frame_stamp_ns=t.newest_frame_stamp_ns,
    )  # fmt: skip
