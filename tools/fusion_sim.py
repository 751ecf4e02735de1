"""In-process simulated sensor streams for the fusion pipeline: LidarScan, VehicleSpeed and GnssFix messages of a
drive, built from tools/sim without processes (for the evaluation harness, the benchmark and tests).

Sweeps go the real way: the simulator's firings (true pose, occlusion, range noise, dropouts) are encoded into
Velodyne packets (drivers/velodyne_encode.py) and decoded by the driver's own ScanAssembler (velodyne-decoder),
so the points, rings and per-point times are what the driver publishes. Speed comes at 50 Hz with the yaw rate
(quantised like the Toyota DBC: 0.01 km/h, 1 deg/s / 4), fixes at 10 Hz with the GNSS error model.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np

from drivers.velodyne_decode import ScanAssembler
from drivers.velodyne_encode import encode_sweep
from edge.config.schema import Config, LidarConfig
from edge.messages import Array, GnssFix, LidarScan, VehicleSpeed
from tools.sim import gnss
from tools.sim.geo import Anchor
from tools.sim.lidar import ROTATION_HZ, LidarSim
from tools.sim.placed import TruePose
from tools.sim.scenario import Scenario
from tools.sim.surface import Surface
from tools.sim.vehicle import Trajectory

SPEED_HZ = 50.0
KMH = 3.6


@dataclass
class SimStep:
    """One sweep and the speed samples and fixes that arrived since the previous one (drive-time order)."""

    scan: LidarScan
    speeds: list[VehicleSpeed] = field(default_factory=list)
    fixes: list[GnssFix] = field(default_factory=list)
    t_s: float = 0.0  # drive time of the sweep's first firing


class SimDrive:
    """A drive of a scenario as in-process messages (stamps: start_ns + drive time; clock "pps")."""

    def __init__(self, sc: Scenario, cfg: Config, *, noise: bool = True, lidar_name: str | None = None) -> None:
        self.scenario = sc
        self.cfg = cfg
        self.surface = Surface(sc)
        self.traj = Trajectory(self.surface, sc.vehicle, sc.seed)
        self.anchor = Anchor(sc.origin_lat_deg, sc.origin_lon_deg)
        self.pose = TruePose(self.traj, self.anchor)
        name = lidar_name or next(iter(cfg.lidar))
        self.lidar_cfg: LidarConfig = cfg.lidar[name]
        self.sim = LidarSim(self.surface, self.traj, self.lidar_cfg, sc.seed, noise=noise)
        self.start_ns = sc.start_ns
        g = next(iter(cfg.gnss.values()), None)
        antenna = g.antenna.xyz_m if g else (1.0, 0.0, 1.8)
        self.antenna = antenna
        _text, self.gnss_track = gnss.render(self.traj, self.anchor, antenna, sc.start, sc.seed)

    @property
    def duration_s(self) -> float:
        return self.traj.duration_s

    def world_of_vehicle(self, t_s: float, x: float, y: float) -> tuple[float, float]:
        """True ENU (east, north) of a vehicle-frame point at drive time t_s."""
        e, n = self.pose.world(t_s, np.array([[x, y]]))[0]
        return float(e), float(n)

    def _speeds(self, t0: float, t1: float, seq0: int) -> list[VehicleSpeed]:
        ts = np.arange(math.ceil(t0 * SPEED_HZ), math.ceil(t1 * SPEED_HZ)) / SPEED_HZ
        ts = ts[(ts >= 0) & (ts < self.traj.duration_s)]
        if ts.size == 0:
            return []
        pose = self.traj.pose(ts)
        out = []
        for k, t in enumerate(ts):
            v = round(float(pose.speed[k]) * KMH, 2) / KMH
            w = math.radians(round(math.degrees(float(pose.yaw_rate[k])) * 4) / 4)
            out.append(
                VehicleSpeed(
                    stamp_ns=self.start_ns + round(t * 1e9),
                    recv_mono_ns=0,
                    seq=seq0 + k,
                    source="sim-can",
                    clock="host",
                    speed_mps=v,
                    yaw_rate_rps=w,
                    signal="SPEED",
                )
            )
        return out

    def _fixes(self, t0: float, t1: float) -> list[GnssFix]:
        tt = self.gnss_track[:, 0]
        sel = np.flatnonzero((tt >= t0) & (tt < t1))
        if sel.size == 0:
            return []
        pose = self.traj.pose(tt[sel])
        out = []
        for k, i in enumerate(sel):
            course = (90.0 - math.degrees(float(pose.yaw[k]))) % 360.0
            stamp = self.start_ns + round(float(tt[i]) * 1e9)
            out.append(
                GnssFix(
                    stamp_ns=stamp,
                    recv_mono_ns=0,
                    seq=int(i),
                    source="sim-gps",
                    clock="gnss",
                    utc_ns=stamp,
                    valid=True,
                    mode=3,
                    quality="gps",
                    lat_deg=float(self.gnss_track[i, 1]),
                    lon_deg=float(self.gnss_track[i, 2]),
                    speed_mps=float(pose.speed[k]),
                    course_deg=course,
                    hdop=0.8,
                    satellites=12,
                )
            )
        return out

    def steps(self, max_sweeps: int | None = None) -> Iterator[SimStep]:
        """Every full rotation of the drive, in order, with the speed samples and fixes up to its end."""
        m = self.sim.model
        per_rot = round(1e6 / ROTATION_HZ / m.sequence_us)
        per_rot -= per_rot % self.sim.per_packet
        asm = ScanAssembler(
            m.name, self.lidar_cfg.cut_angle_deg, self.lidar_cfg.min_range_m, self.lidar_cfg.max_range_m
        )
        from drivers.velodyne_models import PRODUCT_BYTE

        product = PRODUCT_BYTE[m.name]
        total = self.sim.firings_total
        first = 0
        seq = 0
        speed_seq = 0
        t_prev = 0.0
        while first < total:
            count = min(per_rot, total - first)
            count -= count % self.sim.per_packet
            if count <= 0:
                break
            f, _hit = self.sim.firings(first, count)
            for pkt in encode_sweep(m.name, "strongest", f):
                scan = asm.feed(0.0, pkt, product)
                if scan is None:
                    continue
                t_scan = scan.device_s % 3600.0
                t_end = t_scan + float(scan.t_offset_s.max()) if scan.t_offset_s.size else t_scan
                speeds = self._speeds(t_prev, t_end, speed_seq)
                speed_seq += len(speeds)
                fixes = self._fixes(t_prev, t_end)
                t_prev = t_end
                msg = LidarScan(
                    stamp_ns=self.start_ns + round(t_scan * 1e9),
                    recv_mono_ns=0,
                    seq=seq,
                    source="sim-velodyne",
                    clock="pps",
                    model=m.name,
                    return_mode="strongest",
                    xyz=Array.from_numpy(scan.xyz),
                    t_offset_s=Array.from_numpy(scan.t_offset_s),
                    ring=Array.from_numpy(scan.ring),
                    intensity=Array.from_numpy(scan.intensity),
                    return_type=Array.from_numpy(scan.return_type),
                )
                seq += 1
                yield SimStep(msg, speeds, fixes, t_scan)
                if max_sweeps is not None and seq >= max_sweeps:
                    return
            first += count
