"""The vehicle's travel in data time, integrated from speed and yaw rate samples (VehicleSpeed).

Distance and heading are integrated sample to sample (trapezoids) and kept for ``keep_s`` of data time, so the
motion between any two frame stamps of that span is known: the frame gap for motion depth is chosen by the
distance actually travelled, the tracks are carried by the travel between the frames processed, and the
coverage watermark carries the distance at its stamp. Before the first sample and after the newest one the
nearest sample's speed is held for at most ``max_age_s``; further out there is no motion. Pure: no bus, no clock.
"""

from __future__ import annotations

import bisect
import math

from services.mono_pipeline.motion import PlanarMotion


class Odometry:
    def __init__(self, keep_s: float = 10.0, max_age_s: float = 1.0) -> None:
        self.keep_ns = round(keep_s * 1e9)
        self.max_age_ns = round(max_age_s * 1e9)
        self.t: list[int] = []  # sample stamps (ns), increasing
        self.v: list[float] = []  # speed (m/s)
        self.w: list[float] = []  # yaw rate (rad/s)
        self.d: list[float] = []  # distance travelled at each sample (m)
        self.yaw: list[float] = []  # heading at each sample (rad)

    def clear(self) -> None:
        for lst in (self.t, self.v, self.w, self.d, self.yaw):
            lst.clear()

    def push(self, stamp_ns: int, speed_mps: float, yaw_rate_rps: float | None) -> None:
        """One sample. A stamp older than the newest is ignored, unless it lies further back than ``keep_s`` (a
        replay that started again): then the history starts afresh."""
        w = yaw_rate_rps or 0.0
        if not (math.isfinite(speed_mps) and math.isfinite(w)):
            return
        if self.t and stamp_ns <= self.t[-1]:
            if stamp_ns >= self.t[-1] - self.keep_ns:
                return
            self.clear()
        if self.t:
            dt = (stamp_ns - self.t[-1]) / 1e9
            self.d.append(self.d[-1] + 0.5 * (self.v[-1] + speed_mps) * dt)
            self.yaw.append(self.yaw[-1] + 0.5 * (self.w[-1] + w) * dt)
        else:
            self.d.append(0.0)
            self.yaw.append(0.0)
        self.t.append(stamp_ns)
        self.v.append(speed_mps)
        self.w.append(w)
        cut = bisect.bisect_left(self.t, stamp_ns - self.keep_ns)
        if cut > 0:
            for lst in (self.t, self.v, self.w, self.d, self.yaw):
                del lst[:cut]

    def speed_at(self, stamp_ns: int) -> tuple[float, float] | None:
        """(speed, yaw rate) of the sample nearest ``stamp_ns``, None when it is further than ``max_age_s``."""
        if not self.t:
            return None
        i = bisect.bisect_left(self.t, stamp_ns)
        best = min((j for j in (i - 1, i) if 0 <= j < len(self.t)), key=lambda j: abs(self.t[j] - stamp_ns))
        if abs(self.t[best] - stamp_ns) > self.max_age_ns:
            return None
        return self.v[best], self.w[best]

    def at(self, stamp_ns: int) -> tuple[float, float] | None:
        """(distance, heading) at ``stamp_ns``: interpolated between samples, the nearest sample's speed held for
        at most ``max_age_s`` outside them; None further out."""
        if not self.t:
            return None
        if stamp_ns <= self.t[0]:
            j = 0
        elif stamp_ns >= self.t[-1]:
            j = len(self.t) - 1
        else:
            i = bisect.bisect_right(self.t, stamp_ns)
            f = (stamp_ns - self.t[i - 1]) / (self.t[i] - self.t[i - 1])
            # within a step the speed is linear: the distance is its integral (the trapezoid's part)
            dt = (stamp_ns - self.t[i - 1]) / 1e9
            v_mid = self.v[i - 1] + 0.5 * f * (self.v[i] - self.v[i - 1])
            w_mid = self.w[i - 1] + 0.5 * f * (self.w[i] - self.w[i - 1])
            return self.d[i - 1] + v_mid * dt, self.yaw[i - 1] + w_mid * dt
        off = stamp_ns - self.t[j]
        if abs(off) > self.max_age_ns:
            return None
        return self.d[j] + self.v[j] * off / 1e9, self.yaw[j] + self.w[j] * off / 1e9

    def distance_at(self, stamp_ns: int) -> float | None:
        a = self.at(stamp_ns)
        return None if a is None else a[0]

    def motion(self, earlier_ns: int, current_ns: int) -> PlanarMotion | None:
        """The current vehicle frame in the earlier one (an arc of the distance and heading change between the
        two stamps), None when either stamp is outside what the samples cover."""
        a, b = self.at(earlier_ns), self.at(current_ns)
        if a is None or b is None or current_ns == earlier_ns:
            return None
        dt = (current_ns - earlier_ns) / 1e9
        return PlanarMotion.from_speed((b[0] - a[0]) / dt, (b[1] - a[1]) / dt, dt)
