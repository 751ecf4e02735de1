"""Tracks across frames and the Observations they publish.

Each frame's measurements are associated (nearest within gate_m, greedy) with the tracks predicted into the
current vehicle frame by the known motion, so one pothole is one track_id. A track is published "provisional"
(after min_hits) while it is still ahead and improving, and "final" once, when it leaves the view (its
predicted position is nearer than the camera sees) or is not seen for max_missed_frames. The measures
reported are those of the best measurement so far (nearest, cleanest road-plane fit).
"""

from __future__ import annotations

import itertools
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal

import cv2
import numpy as np

from edge.messages import Array, Observation
from services.mono_pipeline.analyse import Measurement
from services.mono_pipeline.motion import PlanarMotion

Status = Literal["provisional", "final"]
TENTATIVE_MISSED = 3  # a track not (yet) confirmed is dropped after this many frames without a measurement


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
    age: int = 1  # frames since the track began (measured or not)
    depths: list[float] = field(default_factory=list)
    seen_position_m: tuple[float, float] = (0.0, 0.0)  # where it was at newest_frame_stamp_ns
    looked: bool = False  # had its second look (services/mono_pipeline/second_look.py)

    def __post_init__(self) -> None:
        self.seen_position_m = self.position_m


def predicted_outline(t: Track) -> np.ndarray:
    """The outline of the track's best measurement moved to where the track is now (vehicle frame)."""
    return np.asarray(t.best.outline_m, np.float64) + np.subtract(t.position_m, t.best.position_m)


def inside(outline: np.ndarray, xy: tuple[float, float]) -> bool:
    if outline.shape[0] < 3:
        return False
    return cv2.pointPolygonTest(outline.astype(np.float32).reshape(-1, 1, 2), (float(xy[0]), float(xy[1])), False) >= 0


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

    def update(
        self,
        found: list[Measurement],
        stamp_ns: int,
        second_look: Callable[[Track], Measurement | None] | None = None,
    ) -> list[tuple[Track, Status]]:
        """Associate this frame's measurements; returns the tracks to publish now with their status.
        ``second_look``: a track measured too few times that leaves the view measured once more in another
        frame (services/mono_pipeline/second_look.py), in this frame's vehicle frame, or None; when it lands on
        the same pothole it is one more hit."""
        pairs = sorted(
            (
                (float(np.hypot(t.position_m[0] - m.position_m[0], t.position_m[1] - m.position_m[1])), ti, mi)
                for ti, t in enumerate(self.tracks)
                for mi, m in enumerate(found)
            ),
            key=lambda x: x[0],
        )
        used_t: set[int] = set()
        used_m: set[int] = set()
        for t in self.tracks:
            t.age += 1
        for d, ti, mi in pairs:
            if ti in used_t or mi in used_m or not self.same(self.tracks[ti], found[mi], d):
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
        self.merge()
        out: list[tuple[Track, Status]] = []
        keep: list[Track] = []
        for t in self.tracks:
            gone = (
                t.position_m[0] < self.final_x_m
                or t.missed > self.max_missed
                or (not self.confirmed(t) and t.missed >= TENTATIVE_MISSED)
            )  # a spike is forgotten soon
            if gone:
                if t.position_m[0] < self.final_x_m:  # left the view measured once: a look in another frame
                    self.look_again(t, second_look)  # (not one missed while in view: that is a spike's way)
                if self.confirmed(t):
                    out.append((t, "final"))
                continue
            keep.append(t)
            if self.confirmed(t) and t.missed == 0 and t.improved:
                out.append((t, "provisional"))
        self.tracks = keep
        return out

    @staticmethod
    def distance(t: Track, m: Measurement) -> float:
        return float(np.hypot(t.position_m[0] - m.position_m[0], t.position_m[1] - m.position_m[1]))

    def look_again(self, t: Track, second_look: Callable[[Track], Measurement | None] | None) -> None:
        """A track not confirmed that leaves the view (or the drive ends): its second look (once), one more hit
        when it lands on the same pothole."""
        if self.confirmed(t) or second_look is None or t.looked:
            return
        t.looked = True
        again = second_look(t)
        if again is not None and self.same(t, again, self.distance(t, again)):
            self.add_look(t, again)

    @staticmethod
    def add_look(t: Track, m: Measurement) -> None:
        """A second look's measurement of the track's pothole (another frame held): one more hit; the track's
        measures stay those of the frames it was tracked in."""
        t.hits += 1
        if m.depth_max_m is not None:
            t.depths.append(m.depth_max_m)

    def same(self, t: Track, m: Measurement, d: float) -> bool:
        """Is ``m`` (``d`` metres from the track's prediction) the track's pothole: within gate_m, or its centroid
        inside the track's predicted outline (a large pothole's centroid moves as more of it shows: far away
        only its far wall does), or the track's inside m's outline. Potholes of a cluster keep their tracks."""
        if d <= self.gate_m:
            return True
        return inside(predicted_outline(t), m.position_m) or inside(m.outline_m, t.position_m)

    def confirmed(self, t: Track) -> bool:
        """Measured at least min_hits times, in at least half of the frames since it began (a flow spike is
        not measured again at the same place on the road)."""
        return t.hits >= self.min_hits and 2 * t.hits >= t.age

    def merge(self) -> None:
        """Two tracks whose centroids lie inside each other's outline are one pothole: keep the one measured more
        often."""
        order = sorted(self.tracks, key=lambda t: -t.hits)
        kept: list[Track] = []
        for t in order:
            twin = next(
                (
                    k
                    for k in kept
                    if inside(predicted_outline(k), t.position_m) and inside(predicted_outline(t), k.position_m)
                ),
                None,
            )
            if twin is None:
                kept.append(t)
                continue
            twin.hits += t.hits
            twin.age = max(twin.age, t.age)
            twin.depths += t.depths
            if t.best.quality > twin.best.quality:
                twin.best = t.best
        self.tracks = sorted(kept, key=lambda t: t.track_id)

    def flush(self, second_look: Callable[[Track], Measurement | None] | None = None) -> list[tuple[Track, Status]]:
        """Every remaining track as final (the end of a drive); those not confirmed have their second look."""
        for t in self.tracks:
            self.look_again(t, second_look)
        out: list[tuple[Track, Status]] = [(t, "final") for t in self.tracks if self.confirmed(t)]
        self.tracks = []
        return out


def to_observation(
    t: Track, status: Status, *, seq: int, source: str, clock: str, recv_mono_ns: int, method: str
) -> Observation:
    m = t.best
    # where the track was at its newest frame (stamp_ns); the measures of its best frame
    pos = t.seen_position_m
    hits_conf = min(1.0, t.hits / 5.0)
    return Observation(
        stamp_ns=t.newest_frame_stamp_ns,
        recv_mono_ns=recv_mono_ns,
        seq=seq,
        source=source,
        clock=clock,  # type: ignore[arg-type]
        pipeline="mono",
        track_id=t.track_id,
        status=status,
        method=method,
        position_m=(pos[0], pos[1], 0.0),
        position_sigma_m=0.05 + 0.02 * max(pos[0], 0.0),
        outline_m=Array.from_numpy(
            m.outline_m.astype(np.float32) + np.array(pos, np.float32) - np.array(m.position_m, np.float32)
        ),
        depth_kind=m.depth_kind,
        depth_max_m=m.depth_max_m,
        depth_mean_m=m.depth_mean_m,
        area_m2=m.area_m2,
        volume_m3=m.volume_m3,
        length_m=m.length_m,
        width_m=m.width_m,
        severity_fhwa=m.severity_fhwa,
        score=m.score,
        score_class=m.score_class,
        confidence=hits_conf,
        coverage=1.0,
        evidence_jpeg=m.evidence_jpeg,
        wireframe_nodes=Array.from_numpy(m.nodes_px.astype(np.float32)),
        wireframe_edges=Array.from_numpy(m.edges.astype(np.int32)),
        newest_frame_stamp_ns=t.newest_frame_stamp_ns,
    )
