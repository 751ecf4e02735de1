"""Vehicle pose at any instant: GNSS fixes interpolated, CAN speed + yaw rate dead reckoning between and
beyond them (outages), heading from course over ground above ~1 m/s else from successive positions, the
antenna lever arm removed so the pose is that of the vehicle origin (ground under the rear axle).

Heading is the compass heading of the vehicle's x axis (radians, clockwise from north). A vehicle-frame
point (x forward, y left) is at E = E0 + x sin h - y cos h, N = N0 + x cos h + y sin h.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass

from edge.messages import GnssFix
from services.tracking.geodesy import LocalFrame

COG_MIN_SPEED_MPS = 1.0
MIN_BASELINE_M = 0.5  # successive positions give a heading once this far apart
HISTORY_S = 120.0


@dataclass(frozen=True)
class Pose:
    t_ns: int
    east_m: float
    north_m: float
    heading_rad: float
    speed_mps: float
    sigma_m: float  # horizontal 1-sigma of the vehicle origin
    georef: str  # "gnss" (interpolated between fixes) or "dead_reckoning"

    def to_enu(self, x: float, y: float) -> tuple[float, float]:
        s, c = math.sin(self.heading_rad), math.cos(self.heading_rad)
        return self.east_m + x * s - y * c, self.north_m + x * c + y * s

    def passed_at(self, behind_m: float) -> int:
        """When (data time) the vehicle was ``behind_m`` metres further back on its way: the moment a point now that
        far past a line crossed it. Whenever a tick happens to look (a tracker busy catching up ticks late), the pass
        is dated when it happened; a stopped vehicle counts as 1 m/s (the estimate stays bounded)."""
        return self.t_ns - int(max(0.0, behind_m) / max(self.speed_mps, 1.0) * 1e9)

    def to_vehicle(self, east: float, north: float) -> tuple[float, float]:
        de, dn = east - self.east_m, north - self.north_m
        s, c = math.sin(self.heading_rad), math.cos(self.heading_rad)
        return de * s + dn * c, -de * c + dn * s


@dataclass(frozen=True)
class _Fix:
    t_ns: int
    east_m: float  # of the vehicle origin (lever arm removed)
    north_m: float
    heading_rad: float
    speed_mps: float
    sigma_m: float


@dataclass(frozen=True)
class _Speed:
    t_ns: int
    speed_mps: float
    yaw_rate_rps: float | None


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


class PoseEstimator:
    """Feed it fixes and speed samples (any order within the history); ask it pose_at(t_ns)."""

    def __init__(
        self,
        antenna_xy_m: tuple[float, float] = (0.0, 0.0),
        *,
        max_fix_gap_s: float = 1.5,
        default_sigma_m: float = 2.5,
        drift_per_m: float = 0.02,
        frame: LocalFrame | None = None,
    ) -> None:
        self.antenna = antenna_xy_m
        self.max_fix_gap_ns = int(max_fix_gap_s * 1e9)
        self.default_sigma_m = default_sigma_m
        self.drift_per_m = drift_per_m
        self.frame = frame
        self._fixes: list[_Fix] = []
        self._speeds: list[_Speed] = []
        self.rejected_fixes = 0

    @property
    def ready(self) -> bool:
        return bool(self._fixes)

    @property
    def newest_fix_ns(self) -> int | None:
        return self._fixes[-1].t_ns if self._fixes else None

    def _sigma(self, fix: GnssFix) -> float:
        if fix.h_acc_m is not None and fix.h_acc_m > 0:
            return float(fix.h_acc_m)
        if fix.hdop is not None and fix.hdop > 0:
            return max(0.5, 1.5 * float(fix.hdop))  # UERE of a standalone receiver ~1.5 m
        return self.default_sigma_m

    def add_fix(self, fix: GnssFix) -> bool:
        """A fix with a position; False (counted) for one without (no fix, invalid, non-finite)."""
        if not fix.valid or fix.lat_deg is None or fix.lon_deg is None or fix.mode == 1:
            self.rejected_fixes += 1
            return False
        if not (math.isfinite(fix.lat_deg) and math.isfinite(fix.lon_deg)):
            self.rejected_fixes += 1
            return False
        if self.frame is None:
            self.frame = LocalFrame(fix.lat_deg, fix.lon_deg)
        ae, an, _ = self.frame.to_enu(fix.lat_deg, fix.lon_deg)
        t = fix.stamp_ns
        speed = fix.speed_mps if fix.speed_mps is not None else self._can_speed(t)
        i = bisect.bisect_left([f.t_ns for f in self._fixes], t)
        prev = self._fixes[i - 1] if i > 0 else None
        if speed is not None and speed >= COG_MIN_SPEED_MPS and fix.course_deg is not None:
            heading = math.radians(fix.course_deg)
        elif prev is not None and math.hypot(ae - prev.east_m, an - prev.north_m) >= MIN_BASELINE_M:
            heading = math.atan2(ae - prev.east_m, an - prev.north_m)
        elif prev is not None:
            heading = prev.heading_rad
        else:
            heading = math.radians(fix.course_deg) if fix.course_deg is not None else 0.0
        # antenna at (ax, ay) in the vehicle frame: origin = antenna - R(h) (ax, ay)
        ax, ay = self.antenna
        s, c = math.sin(heading), math.cos(heading)
        e0 = ae - (ax * s - ay * c)
        n0 = an - (ax * c + ay * s)
        self._fixes.insert(i, _Fix(t, e0, n0, heading, speed or 0.0, self._sigma(fix)))
        self._trim(t)
        return True

    def add_speed(self, t_ns: int, speed_mps: float, yaw_rate_rps: float | None) -> None:
        if not math.isfinite(speed_mps):
            return
        s = _Speed(t_ns, speed_mps, yaw_rate_rps if yaw_rate_rps is None or math.isfinite(yaw_rate_rps) else None)
        if self._speeds and t_ns < self._speeds[-1].t_ns:
            bisect.insort(self._speeds, s, key=lambda v: v.t_ns)
        else:
            self._speeds.append(s)
        self._trim(t_ns)

    def _trim(self, now_ns: int) -> None:
        horizon = now_ns - int(HISTORY_S * 1e9)
        while len(self._fixes) > 2 and self._fixes[0].t_ns < horizon:
            self._fixes.pop(0)
        while len(self._speeds) > 2 and self._speeds[0].t_ns < horizon:
            self._speeds.pop(0)

    def _can_speed(self, t_ns: int) -> float | None:
        if not self._speeds:
            return None
        i = bisect.bisect_right([s.t_ns for s in self._speeds], t_ns)
        return self._speeds[max(0, i - 1)].speed_mps

    def latest_speed(self) -> float:
        if self._speeds:
            return self._speeds[-1].speed_mps
        return self._fixes[-1].speed_mps if self._fixes else 0.0

    def pose_at(self, t_ns: int) -> Pose | None:
        """The pose at t_ns; None only before any fix. Between two fixes no further apart than
        max_fix_gap_s: interpolated; otherwise dead reckoning from the nearest fix (sigma grows)."""
        if not self._fixes:
            return None
        times = [f.t_ns for f in self._fixes]
        i = bisect.bisect_right(times, t_ns)
        if 0 < i < len(self._fixes):
            a, b = self._fixes[i - 1], self._fixes[i]
            if b.t_ns - a.t_ns <= self.max_fix_gap_ns:
                w = (t_ns - a.t_ns) / max(1, b.t_ns - a.t_ns)
                h = a.heading_rad + w * _wrap(b.heading_rad - a.heading_rad)
                return Pose(
                    t_ns,
                    a.east_m + w * (b.east_m - a.east_m),
                    a.north_m + w * (b.north_m - a.north_m),
                    _wrap(h),
                    a.speed_mps + w * (b.speed_mps - a.speed_mps),
                    max(a.sigma_m, b.sigma_m),
                    "gnss",
                )
        anchor = self._fixes[i - 1] if i > 0 else self._fixes[0]
        if t_ns == anchor.t_ns:
            return Pose(
                t_ns, anchor.east_m, anchor.north_m, anchor.heading_rad, anchor.speed_mps, anchor.sigma_m, "gnss"
            )
        return self._dead_reckon(anchor, t_ns)

    def _dead_reckon(self, anchor: _Fix, t_ns: int) -> Pose:
        """Integrate speed and yaw rate from the anchor fix to t_ns (forwards or backwards)."""
        sign = 1 if t_ns >= anchor.t_ns else -1
        lo, hi = sorted((anchor.t_ns, t_ns))
        # piecewise-constant samples: each holds from its stamp to the next one
        knots = [s for s in self._speeds if lo < s.t_ns < hi]
        before = [s for s in self._speeds if s.t_ns <= lo]
        start = before[-1] if before else (knots[0] if knots else None)
        segs: list[tuple[int, int, float, float]] = []
        cur_t = lo
        cur_v = start.speed_mps if start else anchor.speed_mps
        cur_w = (start.yaw_rate_rps or 0.0) if start else 0.0
        for s in knots:
            segs.append((cur_t, s.t_ns, cur_v, cur_w))
            cur_t, cur_v, cur_w = s.t_ns, s.speed_mps, s.yaw_rate_rps or 0.0
        segs.append((cur_t, hi, cur_v, cur_w))
        if sign < 0:
            segs.reverse()
        e, n, h = anchor.east_m, anchor.north_m, anchor.heading_rad
        dist = 0.0
        for t0, t1, v, w in segs:
            dt = sign * (t1 - t0) / 1e9
            if abs(w) > 1e-6:  # exact arc for constant speed and yaw rate
                h1 = h - w * dt  # yaw rate counter-clockwise positive; heading clockwise
                r = v / w
                e += r * (math.cos(h1) - math.cos(h))
                n += r * (math.sin(h) - math.sin(h1))
                h = h1
            else:
                e += v * dt * math.sin(h)
                n += v * dt * math.cos(h)
            dist += abs(v * dt)
        dt_total = abs(t_ns - anchor.t_ns) / 1e9
        sigma = anchor.sigma_m + self.drift_per_m * dist + 0.05 * dt_total
        return Pose(t_ns, e, n, _wrap(h), cur_v if sign > 0 else anchor.speed_mps, sigma, "dead_reckoning")
