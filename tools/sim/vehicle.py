"""The vehicle: its speed profile, lateral wander in the lane, and the body's pitch, roll and heave.

The speed profile is planned along the route (targets per segment, stops with dwell, acceleration limited
both ways) and integrated to time. The body follows the road under its four wheels through a second-order
suspension (1.3 Hz, damping 0.35) plus pitch from longitudinal acceleration (braking dips the nose).
Everything is sampled at 1 kHz; :meth:`Trajectory.pose` interpolates. Body frame: x forward, y left, z up,
origin on the ground under the rear axle; pitch positive is nose down, roll positive is left side up.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.signal import bilinear, lfilter, lfilter_zi

from edge.transforms import rpy_matrix  # re-exported: the one definition of extrinsics
from tools.sim.scenario import MPH, VehicleSpec
from tools.sim.surface import Surface

RATE_HZ = 1000.0
WHEELBASE_M = 2.7
TRACK_M = 1.6
SUSPENSION_HZ = 1.3
SUSPENSION_DAMPING = 0.35
PITCH_PER_ACCEL = 0.008  # rad of nose-down pitch per m/s^2 of deceleration
DS_M = 0.05


@dataclass
class Poses:
    """Body poses at given times (arrays of the same length)."""

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    z: np.ndarray
    yaw: np.ndarray
    pitch: np.ndarray
    roll: np.ndarray
    speed: np.ndarray
    yaw_rate: np.ndarray
    s: np.ndarray

    def rotation(self) -> np.ndarray:
        """(N, 3, 3) body-to-world rotations R = Rz(yaw) Ry(pitch) Rx(roll)."""
        return rpy_matrix(self.roll, self.pitch, self.yaw)


def speed_plan(spec: VehicleSpec, length_m: float) -> tuple[np.ndarray, np.ndarray]:
    """(t, s) samples of the drive: distance along the route against time."""
    segs = spec.segments
    if not segs:
        v_const = (spec.speed_mph or 0.0) * MPH
        if v_const <= 0:
            return np.array([0.0, spec.duration_s]), np.array([0.0, 0.0])
        return np.array([0.0, length_m / v_const]), np.array([0.0, length_m])
    s = np.arange(0.0, length_m + DS_M, DS_M)
    target = np.zeros_like(s)
    stops: list[tuple[float, float]] = []
    lo = 0.0
    for seg in segs:
        if seg.stop_s > 0:
            stops.append((lo, seg.stop_s))
            continue
        hi = min(seg.until_m, length_m + DS_M)
        target[(s >= lo) & (s < hi + DS_M)] = seg.mph * MPH
        lo = hi
    v = target.copy()
    for s_stop, _ in stops:
        v[round(s_stop / DS_M) if s_stop < length_m else -1] = 0.0
    a2 = 2 * spec.max_accel_mps2 * DS_M
    for i in range(v.size - 2, -1, -1):
        v[i] = min(v[i], math.sqrt(v[i + 1] ** 2 + a2))
    for i in range(1, v.size):
        if v[i - 1] > 0 or i - 1 in {round(st / DS_M) for st, _ in stops}:
            v[i] = min(v[i], math.sqrt(v[i - 1] ** 2 + a2))
    if v.max() <= 0:
        return np.array([0.0, spec.duration_s]), np.array([0.0, 0.0])
    vm = np.maximum((v[:-1] + v[1:]) / 2, 0.05)
    t = np.concatenate([[0.0], np.cumsum(DS_M / vm)])
    ts, ss = list(t), list(s)
    for s_stop, dwell in sorted(stops, reverse=True):
        k = round(s_stop / DS_M)
        ts = ts[: k + 1] + [ts[k] + dwell] + [x + dwell for x in ts[k + 1 :]]
        ss = [*ss[: k + 1], ss[k], *ss[k + 1 :]]
    return np.asarray(ts), np.asarray(ss)


def _second_order(u: np.ndarray, hz: float, zeta: float) -> np.ndarray:
    w = 2 * math.pi * hz
    b, a = bilinear([w * w], [1.0, 2 * zeta * w, w * w], fs=RATE_HZ)
    zi = lfilter_zi(b, a) * u[0]
    out, _ = lfilter(b, a, u, zi=zi)
    return np.asarray(out)


class Trajectory:
    def __init__(self, surface: Surface, spec: VehicleSpec, seed: int) -> None:
        road = surface.road
        tp, sp = speed_plan(spec, road.spec.length_m)
        self.duration_s = float(tp[-1])
        v_end = (sp[-1] - sp[-2]) / (tp[-1] - tp[-2])
        tp, sp = np.append(tp, tp[-1] + 2.0), np.append(sp, sp[-1] + 2.0 * v_end)  # keeps going past the end
        t = np.arange(0.0, self.duration_s + 0.5, 1.0 / RATE_HZ)
        s = np.interp(t, tp, sp)
        rng = np.random.default_rng([seed, 0x7EE1])
        ph = rng.uniform(0, 2 * np.pi, 2)
        lat = road.lane_center_t(spec.lane) + spec.wander_m * (
            0.7 * np.sin(2 * np.pi * s / 55.0 + ph[0]) + 0.3 * np.sin(2 * np.pi * s / 17.0 + ph[1])
        )
        x, y = road.point(s, lat)
        v = np.gradient(s, t)
        dlat = np.gradient(lat, t) / np.maximum(v, 0.1)
        yaw = road.heading(s) + np.arctan(dlat)
        c, sn = np.cos(yaw), np.sin(yaw)
        wheels = [(0.0, TRACK_M / 2), (0.0, -TRACK_M / 2), (WHEELBASE_M, TRACK_M / 2), (WHEELBASE_M, -TRACK_M / 2)]
        zw = []
        for bx, by in wheels:
            wx, wy = x + c * bx - sn * by, y + sn * bx + c * by
            zw.append(surface.height(wx, wy, roughness=False))
        rl, rr, fl, fr = zw
        pitch_geom = -np.arctan(((fl + fr) - (rl + rr)) / 2 / WHEELBASE_M)
        roll_geom = np.arctan(((rl + fl) - (rr + fr)) / 2 / TRACK_M)
        heave_geom = (rl + rr) / 2
        acc = _second_order(np.gradient(v, t), 2.0, 0.7)
        self.t = t
        self.s = s
        self.x = x
        self.y = y
        self.z = _second_order(heave_geom, SUSPENSION_HZ, SUSPENSION_DAMPING)
        self.pitch = _second_order(pitch_geom, SUSPENSION_HZ, SUSPENSION_DAMPING) - PITCH_PER_ACCEL * acc
        self.roll = _second_order(roll_geom, SUSPENSION_HZ, SUSPENSION_DAMPING)
        self.yaw = np.unwrap(yaw)
        self.speed = v
        self.accel = acc
        self.yaw_rate = np.gradient(self.yaw, t)

    def pose(self, times: np.ndarray | float) -> Poses:
        tt = np.atleast_1d(np.asarray(times, dtype=np.float64))
        f = (tt * RATE_HZ).clip(0, self.t.size - 1.001)
        i = f.astype(np.int64)
        w = f - i

        def lerp(a: np.ndarray) -> np.ndarray:
            return a[i] * (1 - w) + a[i + 1] * w

        return Poses(
            tt,
            lerp(self.x),
            lerp(self.y),
            lerp(self.z),
            lerp(self.yaw),
            lerp(self.pitch),
            lerp(self.roll),
            lerp(self.speed),
            lerp(self.yaw_rate),
            lerp(self.s),
        )
