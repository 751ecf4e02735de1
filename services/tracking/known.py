"""Known potholes: the stored potholes around the vehicle (read from the queue) and what this drive decides of each.

The queue is asked for the potholes within a radius (200 m, or twice the alert horizon at the current speed) when
the vehicle has moved 50 m from the last centre or ``KNOWN_REFRESH_S`` of data time has passed. Each tick, per
known pothole: in view (the view box ahead of the vehicle) marks it seen-able; an active one ahead within the alert
horizon and in the driving path gives one "known" alert per pass; once the vehicle is far enough past it and the
pass may be decided (the engine's rule, the same as for the tracks that may claim it: the late-observation window
has gone by and every running pipeline's coverage watermark is past it) a pothole that was in view, that no track
of this drive claimed and that no open track is near was not seen on this pass. A finished track claims the
nearest unclaimed one within its gate (3 sigma of both positions, capped at gate_m): a claimed pothole is not
judged "not seen" and is not matched twice.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from edge.config.schema import TrackerConfig
from edge.health import HealthTracker
from edge.queue import Queue, QueueError
from edge.queue.store import StoredPothole
from services.tracking.alerts import AlertSpec, known_pothole_alert
from services.tracking.fuse import Fused
from services.tracking.geodesy import LocalFrame
from services.tracking.pose import Pose

KNOWN_REFRESH_S = 2.0


@dataclass
class KnownPothole:
    """A stored pothole near the vehicle, in the drive's ENU frame, with this pass's state."""

    pothole: StoredPothole
    east_m: float
    north_m: float
    in_view: bool = False
    alerted: bool = False
    passed_ns: int | None = None  # data time at which the vehicle was first far enough past it


@dataclass(frozen=True)
class KnownAlert:
    """Alert the driver of a known pothole ahead (at its stored position)."""

    spec: AlertSpec
    latlon: tuple[float, float]


@dataclass(frozen=True)
class NotSeen:
    """A known pothole that was in view on this pass and not seen: record the pass."""

    uuid: str


class KnownPotholes:
    """The stored potholes around the vehicle and the claims of this drive's tracks on them."""

    def __init__(self, cfg: TrackerConfig, queue: Queue, health: HealthTracker) -> None:
        self.cfg = cfg
        self.queue = queue
        self.health = health
        self.items: dict[str, KnownPothole] = {}
        self.claimed: set[str] = set()  # matched by a track in this drive, or recorded as not seen
        self._refreshed_ns = 0
        self._centre: tuple[float, float] | None = None

    def refresh(self, frame: LocalFrame, e: float, n: float, now_ns: int, speed_mps: float) -> None:
        """Read the potholes around (e, n) from the queue again when the vehicle has moved or the list is old;
        a pothole already known keeps its pass state. A queue error keeps the old list (and is a health error)."""
        moved = self._centre is None or math.hypot(e - self._centre[0], n - self._centre[1]) > 50
        if not moved and now_ns - self._refreshed_ns < int(KNOWN_REFRESH_S * 1e9):
            return
        la, lo, _ = frame.to_wgs84(e, n)
        radius = max(200.0, speed_mps * self.cfg.alert_horizon_s * 2)
        try:
            near = self.queue.nearby(la, lo, radius)
        except QueueError as exc:
            self.health.error("queue", str(exc))
            return
        fresh: dict[str, KnownPothole] = {}
        for p in near:
            ke, kn, _ = frame.to_enu(p.lat_deg, p.lon_deg)
            old = self.items.get(p.uuid)
            fresh[p.uuid] = (
                KnownPothole(p, ke, kn, old.in_view, old.alerted, old.passed_ns) if old else KnownPothole(p, ke, kn)
            )
        self.items = fresh
        self._refreshed_ns, self._centre = now_ns, (e, n)

    def refresh_if_unread(self, frame: LocalFrame, e: float, n: float, now_ns: int, speed_mps: float) -> None:
        """Refresh about (e, n) when the list is empty or was never read (a track finished before any tick)."""
        if not self.items or self._centre is None:
            self.refresh(frame, e, n, now_ns, speed_mps)

    def claim_match(self, f: Fused) -> StoredPothole | None:
        """The nearest unclaimed known pothole within the fused track's gate, now claimed; None when none is."""
        best: tuple[float, KnownPothole] | None = None
        for k in self.items.values():
            if k.pothole.uuid in self.claimed:
                continue
            d = math.hypot(k.east_m - f.east_m, k.north_m - f.north_m)
            if d <= min(self.cfg.gate_m, 3 * math.hypot(f.sigma_m, k.pothole.position_sigma_m)) and (
                best is None or d < best[0]
            ):
                best = (d, k)
        if best is None:
            return None
        self.claimed.add(best[1].pothole.uuid)
        return best[1].pothole

    def step(
        self,
        pose: Pose,
        now_ns: int,
        decidable: Callable[[int], bool],
        open_track_near: Callable[[float, float], bool],
    ) -> list[KnownAlert | NotSeen]:
        """This tick's decisions, in order, with the vehicle at ``pose``; ``decidable(passed_ns)`` says whether a
        pass at that data time may be decided now (no observation of it can still be on its way);
        ``open_track_near(e, n)`` says whether a track still open lies within the gate of a point (it may yet
        claim the pothole)."""
        c = self.cfg
        out: list[KnownAlert | NotSeen] = []
        for k in list(self.items.values()):
            x, y = pose.to_vehicle(k.east_m, k.north_m)
            if c.view_min_x_m <= x <= c.view_max_x_m and abs(y) <= c.view_half_width_m:
                k.in_view = True
            if not k.alerted and k.pothole.status == "active":
                spec = known_pothole_alert(
                    pose,
                    k.east_m,
                    k.north_m,
                    k.pothole.severity_fhwa,
                    k.pothole.uuid,
                    horizon_s=c.alert_horizon_s,
                    min_severity=c.alert_min_severity,
                    path_half_width_m=c.path_half_width_m,
                )
                if spec is not None:
                    k.alerted = True
                    out.append(KnownAlert(spec, (k.pothole.lat_deg, k.pothole.lon_deg)))
            behind = -x - (c.pass_margin_m + c.gate_m + 1.0)
            if behind > 0:
                if k.passed_ns is None:  # when it went that far behind, not when this tick noticed
                    k.passed_ns = pose.passed_at(behind)
                if not decidable(k.passed_ns):
                    continue  # the tracks that may claim it are held open as long (late observations)
                if k.in_view and k.pothole.uuid not in self.claimed and not open_track_near(k.east_m, k.north_m):
                    out.append(self._not_seen(k))
                k.in_view = False
                k.alerted = False
                k.passed_ns = None
        return out

    def undecided(self) -> list[NotSeen]:
        """At stop: the potholes passed, in view and unclaimed, still waiting out the late window, are not seen."""
        out: list[NotSeen] = []
        for k in self.items.values():
            if k.passed_ns is not None and k.in_view and k.pothole.uuid not in self.claimed:
                out.append(self._not_seen(k))
                k.passed_ns = None
        return out

    def _not_seen(self, k: KnownPothole) -> NotSeen:
        self.claimed.add(k.pothole.uuid)
        return NotSeen(k.pothole.uuid)
