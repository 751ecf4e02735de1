"""Ego-motion in the odometry frame: speed and yaw rate integrated over time (CAN first, GNSS as the fallback).

The odometry frame is where the vehicle started (x forward, y left at that moment); it drifts slowly and never
jumps: GNSS never moves it. Each accepted sample (t, v, w) closes an interval from the previous knot, integrated
with the trapezoid rule on (v, w); poses between knots are interpolated and poses after the last knot are
extrapolated with the last velocity. GNSS speed and course are used only while no CAN speed came for
``fallback_after_s`` (the yaw rate then comes from the change of course between fixes).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

NS = 1e-9


@dataclass
class OdometryCounters:
    can: int = 0
    gnss_used: int = 0
    gnss_ignored: int = 0
    out_of_order: int = 0
    rejected: int = 0  # non-finite or implausible samples


class Odometry:
    """2-D poses (x, y, yaw) of the vehicle in the odometry frame as a function of time (UTC ns)."""

    def __init__(
        self,
        *,
        fallback_after_s: float = 0.3,
        max_extrapolate_s: float = 1.0,
        history_s: float = 10.0,
        max_speed_mps: float = 70.0,
    ) -> None:
        self.fallback_after_ns = int(fallback_after_s * 1e9)
        self.max_extrapolate_ns = int(max_extrapolate_s * 1e9)
        self.history_ns = int(history_s * 1e9)
        self.max_speed = max_speed_mps
        self._t: deque[int] = deque()
        self._x: deque[float] = deque()
        self._y: deque[float] = deque()
        self._yaw: deque[float] = deque()
        self._v: deque[float] = deque()
        self._w: deque[float] = deque()
        self._s: deque[float] = deque()  # distance travelled at each knot
        self._arrays: tuple[np.ndarray, ...] | None = None
        self.last_can_ns: int | None = None
        self._last_course: tuple[int, float] | None = None
        self.source = "none"  # "can", "gnss" or "none": where the newest knot came from
        self.distance_m = 0.0
        self.counters = OdometryCounters()

    @property
    def ready(self) -> bool:
        return len(self._t) > 0

    @property
    def last_ns(self) -> int | None:
        return self._t[-1] if self._t else None

    def _append(self, t_ns: int, v: float, w: float) -> None:
        if not self._t:
            self._t.append(t_ns)
            for d, val in (
                (self._x, 0.0),
                (self._y, 0.0),
                (self._yaw, 0.0),
                (self._v, v),
                (self._w, w),
                (self._s, 0.0),
            ):
                d.append(val)
            self._arrays = None
            return
        dt = (t_ns - self._t[-1]) * NS
        vm = 0.5 * (v + self._v[-1])
        wm = 0.5 * (w + self._w[-1])
        yaw0 = self._yaw[-1]
        ym = yaw0 + 0.5 * wm * dt
        self._t.append(t_ns)
        self._x.append(self._x[-1] + vm * dt * math.cos(ym))
        self._y.append(self._y[-1] + vm * dt * math.sin(ym))
        self._yaw.append(yaw0 + wm * dt)
        self._v.append(v)
        self._w.append(w)
        self.distance_m += abs(vm * dt)
        self._s.append(self.distance_m)
        while len(self._t) > 2 and t_ns - self._t[0] > self.history_ns:
            self._t.popleft()
            for d in (self._x, self._y, self._yaw, self._v, self._w, self._s):
                d.popleft()
        self._arrays = None

    def _check(self, t_ns: int, v: float) -> bool:
        if not (math.isfinite(v) and abs(v) <= self.max_speed):
            self.counters.rejected += 1
            return False
        if self._t and t_ns <= self._t[-1]:
            self.counters.out_of_order += 1
            return False
        return True

    def add_speed(self, t_ns: int, speed_mps: float, yaw_rate_rps: float | None) -> bool:
        """A CAN sample; True when it was used."""
        w = yaw_rate_rps if yaw_rate_rps is not None and math.isfinite(yaw_rate_rps) else None
        if not self._check(t_ns, speed_mps):
            return False
        if w is None:  # no yaw rate on this bus: keep the last one (or the course's)
            w = self._w[-1] if self._w else 0.0
        self.last_can_ns = t_ns
        self.counters.can += 1
        self._append(t_ns, speed_mps, w)
        self.source = "can"
        return True

    def add_gnss(self, t_ns: int, speed_mps: float | None, course_deg: float | None) -> bool:
        """A GNSS fix's speed and course; used only while CAN is silent. True when it was used."""
        w: float | None = None
        if course_deg is not None and math.isfinite(course_deg):
            if self._last_course is not None and 0 < t_ns - self._last_course[0] < 2_000_000_000:
                d = (course_deg - self._last_course[1] + 180.0) % 360.0 - 180.0
                w = -math.radians(d) / ((t_ns - self._last_course[0]) * NS)  # course is clockwise
            self._last_course = (t_ns, course_deg)
        if speed_mps is None:
            return False
        if self.last_can_ns is not None and t_ns - self.last_can_ns < self.fallback_after_ns:
            self.counters.gnss_ignored += 1
            return False
        if not self._check(t_ns, speed_mps):
            return False
        if w is None or (speed_mps < 1.0):  # course is noise when standing
            w = 0.0
        self.counters.gnss_used += 1
        self._append(t_ns, speed_mps, w)
        self.source = "gnss"
        return True

    def speed_at(self, t_ns: int) -> float:
        if not self._t:
            return 0.0
        a = self._as_arrays()
        return float(np.interp(t_ns, a[0], a[4]))

    def distance_at(self, t_ns: int) -> float:
        """Distance travelled up to ``t_ns`` (interpolated between knots, extrapolated after the last like
        :meth:`pose_at`). A consumer that runs behind its speed samples (a sweep processed late) measures its
        travel with this, not with :attr:`distance_m`, which is the travel up to the newest sample."""
        if not self._t:
            return 0.0
        a = self._as_arrays()
        t, s = a[0], a[6]
        if t_ns > t[-1]:
            dt = min(t_ns - int(t[-1]), self.max_extrapolate_ns) * NS
            return float(s[-1]) + abs(float(a[4][-1])) * dt
        return float(np.interp(float(t_ns - t[0]), (t - t[0]).astype(np.float64), s))

    def _as_arrays(self) -> tuple[np.ndarray, ...]:
        if self._arrays is None:
            t = np.asarray(self._t, dtype=np.int64)
            self._arrays = (
                t,
                np.asarray(self._x),
                np.asarray(self._y),
                np.asarray(self._yaw),
                np.asarray(self._v),
                np.asarray(self._w),
                np.asarray(self._s),
            )
        return self._arrays

    def pose_at(self, t_ns: np.ndarray | int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(x, y, yaw) at the given times; before the first knot the first pose, after the last extrapolated."""
        if not self._t:
            raise ValueError("odometry has no speed sample yet")
        t, x, y, yaw, v, w, _s = self._as_arrays()
        q = np.atleast_1d(np.asarray(t_ns, dtype=np.int64))
        rel = (q - t[0]).astype(np.float64)
        tr = (t - t[0]).astype(np.float64)
        px = np.interp(rel, tr, x)
        py = np.interp(rel, tr, y)
        pyaw = np.interp(rel, tr, yaw)
        after = q > t[-1]
        if after.any():
            dt = np.minimum((q[after] - t[-1]).astype(np.float64), self.max_extrapolate_ns) * NS
            yaw_mid = yaw[-1] + 0.5 * w[-1] * dt
            px[after] = x[-1] + v[-1] * dt * np.cos(yaw_mid)
            py[after] = y[-1] + v[-1] * dt * np.sin(yaw_mid)
            pyaw[after] = yaw[-1] + w[-1] * dt
        return px, py, pyaw

    def gap_ns(self, t_ns: int) -> int:
        """How far t_ns lies after the newest knot (0 when inside the history)."""
        return max(0, t_ns - self._t[-1]) if self._t else 1 << 62


def compose(pose: tuple[float, float, float], x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Vehicle-frame points at ``pose`` -> odometry frame."""
    px, py, yaw = pose
    c, s = math.cos(yaw), math.sin(yaw)
    return px + c * x - s * y, py + s * x + c * y


def inverse(pose: tuple[float, float, float], x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Odometry-frame points -> the vehicle frame at ``pose``."""
    px, py, yaw = pose
    c, s = math.cos(yaw), math.sin(yaw)
    dx, dy = np.asarray(x) - px, np.asarray(y) - py
    return c * dx + s * dy, -s * dx + c * dy
