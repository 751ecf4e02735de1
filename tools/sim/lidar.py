"""The simulated Velodyne: firing sequences ray-cast against the road while the vehicle moves, into packets.

Each firing sequence is placed at its own time (the model's sequence period, 10 Hz rotation), the body pose is
taken at that time, and every laser's ray (the model's elevation and azimuth offset, the azimuth advanced by
its firing offset) is cast with occlusion. Range noise (sigma 2 cm), the model's range quantisation (by the
encoder) and dropouts (1 %, 40 % on water) are applied; rays that hit nothing within max range are "no return".
Packets are built by drivers/velodyne_encode.py; a position packet (GPRMC, PPS locked) goes out once a second.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from drivers.velodyne_encode import Firings, encode_position_packet, encode_sweep
from drivers.velodyne_models import Model, model
from edge.config.schema import LidarConfig
from tools.sim.surface import Surface
from tools.sim.vehicle import Trajectory, rpy_matrix

ROTATION_HZ = 10.0
RANGE_SIGMA_M = 0.02
DROPOUT = 0.01
WATER_DROPOUT = 0.4
CHUNK_PACKETS = 150  # ~ one rotation of a 32-laser model per chunk
HOUR_US = 3_600_000_000


@dataclass
class Packet:
    """One UDP payload and the time (s after the drive start) the sensor sends it."""

    t_s: float
    port_kind: str  # "data" or "position"
    payload: bytes


class LidarSim:
    def __init__(
        self,
        surface: Surface,
        traj: Trajectory,
        cfg: LidarConfig,
        seed: int,
        noise: bool = True,
        start_us_past_hour: int = 0,
    ) -> None:
        self.surface = surface
        self.traj = traj
        self.cfg = cfg
        self.model: Model = model(cfg.model)
        self.seed = seed
        self.noise = noise
        self.start_us = start_us_past_hour
        ex = cfg.extrinsic
        self.r_ext = rpy_matrix(*(math.radians(a) for a in ex.rpy_deg))
        self.t_ext = np.asarray(ex.xyz_m, dtype=np.float64)
        m = self.model
        el = np.radians(np.asarray(m.elevation_deg))
        self._cos_el, self._sin_el = np.cos(el), np.sin(el)
        self._az_off = np.asarray(m.azimuth_offset_deg)
        self._laser_us = m.laser_offset_us()
        self.per_packet = m.firings_per_packet("strongest")

    @property
    def firings_total(self) -> int:
        n = int(self.traj.duration_s * 1e6 / self.model.sequence_us)
        return n - n % self.per_packet

    def firings(self, first: int, count: int, rng: np.random.Generator | None = None) -> tuple[Firings, np.ndarray]:
        """Firing sequences first..first+count-1: the encoder's input and (F, L, 3) world hit points (NaN none)."""
        m = self.model
        seq = first + np.arange(count)
        t = seq * m.sequence_us * 1e-6
        az = np.mod(360.0 * ROTATION_HZ * t, 360.0)
        rate = 360.0 * ROTATION_HZ * 1e-6  # degrees per microsecond
        a = np.radians(az[:, None] + rate * self._laser_us[None, :] + self._az_off[None, :])
        d_s = np.stack(
            [self._cos_el * np.cos(a), -self._cos_el * np.sin(a), np.broadcast_to(self._sin_el, a.shape)], axis=-1
        )
        pose = self.traj.pose(t)
        r_body = pose.rotation()  # (F, 3, 3)
        r_sensor = r_body @ self.r_ext
        origin = np.stack([pose.x, pose.y, pose.z], axis=1) + r_body @ self.t_ext
        d_w = np.einsum("fij,flj->fli", r_sensor, d_s)
        o_w = np.broadcast_to(origin[:, None, :], d_w.shape)
        xm, ym = float(pose.x.mean()), float(pose.y.mean())
        near = self._features_near(xm, ym)
        rng_true = _cast(
            self.surface, o_w.reshape(-1, 3), d_w.reshape(-1, 3), near, self.cfg.max_range_m + 0.5
        ).reshape(a.shape)
        hit = o_w + rng_true[..., None] * d_w
        rng_m = rng_true.copy()
        flat = hit.reshape(-1, 3)
        good = np.isfinite(flat[:, 0])
        inten = np.zeros(flat.shape[0])
        water = np.zeros(flat.shape[0], dtype=bool)
        if good.any():
            sub = self.surface.around(xm, ym, self.cfg.max_range_m + 5.0)
            st = sub.route_st(flat[good, 0], flat[good, 1], float(pose.s.mean()))
            _, i_g, w_g = sub.appearance(flat[good, 0], flat[good, 1], st)
            inten[good] = i_g
            water[good] = w_g
        inten = inten.reshape(a.shape)
        water = water.reshape(a.shape)
        if self.noise:
            g = rng if rng is not None else np.random.default_rng([self.seed, first])
            rng_m = rng_m + g.normal(0.0, RANGE_SIGMA_M, a.shape)
            drop = g.random(a.shape) < np.where(water, WATER_DROPOUT, DROPOUT)
            rng_m[drop] = np.nan
            inten = inten * g.uniform(0.8, 1.2, a.shape)
        valid = np.isfinite(rng_m) & (rng_m >= self.cfg.min_range_m) & (rng_m <= self.cfg.max_range_m)
        rng_m = np.where(valid, rng_m, 0.0)
        hit[~valid] = np.nan
        time_us = self.start_us + t * 1e6
        f = Firings(azimuth_deg=az, time_us=time_us, range_m=rng_m, intensity=np.where(valid, inten, 0.0))
        return f, hit

    def _features_near(self, x: float, y: float) -> list:
        reach = self.cfg.max_range_m + 5.0
        feats = self.surface.potholes + [d for d in self.surface.distractors if d.spec.height_m != 0.0]
        return [f for f in feats if math.hypot(f.cx - x, f.cy - y) < reach]

    def packets(self, utc_start_s: float, lat_lon: tuple[np.ndarray, np.ndarray, np.ndarray]) -> Iterator[Packet]:
        """Every packet of the drive in time order. lat_lon: (t, lat, lon) of the antenna for GPRMC."""
        import datetime as dt

        m = self.model
        period_s = m.packet_period_us("strongest") * 1e-6
        total = self.firings_total
        chunk = CHUNK_PACKETS * self.per_packet
        next_pos = 1.0
        tt, la, lo = lat_lon
        for first in range(0, total, chunk):
            count = min(chunk, total - first)
            f, _ = self.firings(first, count)
            pkts = encode_sweep(m.name, "strongest", f)
            t0 = first * m.sequence_us * 1e-6
            for k, p in enumerate(pkts):
                t_send = t0 + (k + 1) * period_s
                while next_pos <= t_send:
                    utc = dt.datetime.fromtimestamp(utc_start_s + next_pos, dt.UTC)
                    lat = float(np.interp(next_pos, tt, la))
                    lon = float(np.interp(next_pos, tt, lo))
                    dev = round(self.start_us + next_pos * 1e6) % HOUR_US
                    yield Packet(next_pos, "position", encode_position_packet(dev, utc, lat, lon, "locked"))
                    next_pos += 1.0
                yield Packet(t_send, "data", p)


def _cast(surface: Surface, o: np.ndarray, d: np.ndarray, feats: list, max_range: float) -> np.ndarray:
    from tools.sim.raycast import cast

    return cast(surface, np.ascontiguousarray(o), np.ascontiguousarray(d), feats, max_range=max_range)
