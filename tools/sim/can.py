"""Simulated vehicle CAN: Toyota SPEED (50 Hz, with its checksum), WHEEL_SPEEDS and yaw rate (80 Hz), or J1939
CCVS1 (10 Hz), encoded with the project's builtin DBCs through cantools, written as a candump log.
"""

from __future__ import annotations

import math

import numpy as np

from drivers.can_decode import load_dbc, toyota_checksum
from tools.sim.vehicle import TRACK_M, Trajectory

TOYOTA_RATES_HZ = {"SPEED": 50.0, "WHEEL_SPEEDS": 80.0, "KINEMATICS": 80.0}
J1939_RATE_HZ = 10.0
KMH = 3.6


def frames(
    traj: Trajectory, protocol: str, dbc: str, source_address: int | None = None
) -> list[tuple[float, int, bool, bytes]]:
    """(t_s, can id, extended, data) of the whole drive, in time order."""
    db = load_dbc(dbc)
    out: list[tuple[float, int, bool, bytes]] = []
    if protocol == "j1939":
        msg = db.get_message_by_name("CCVS1")
        sa = 0 if source_address is None else source_address
        can_id = (msg.frame_id & ~0xFF) | sa
        for t in np.arange(0.0, traj.duration_s, 1.0 / J1939_RATE_HZ):
            v = float(traj.pose(t).speed[0]) * KMH
            data = msg.encode({s.name: (v if s.name == "WheelBasedVehicleSpeed" else 0) for s in msg.signals})
            out.append((float(t), can_id, True, bytes(data)))
        return out
    speed = db.get_message_by_name("SPEED")
    wheels = db.get_message_by_name("WHEEL_SPEEDS")
    kin = db.get_message_by_name("KINEMATICS")
    for name, rate in TOYOTA_RATES_HZ.items():
        ts = np.arange(0.0, traj.duration_s, 1.0 / rate)
        pose = traj.pose(ts)
        for k, t in enumerate(ts):
            v = float(pose.speed[k])
            w = float(pose.yaw_rate[k])
            if name == "SPEED":
                raw = bytearray(speed.encode({"ENCODER": k % 256, "SPEED": round(v * KMH, 2), "CHECKSUM": 0}))
                raw[-1] = toyota_checksum(speed.frame_id, raw)
                out.append((float(t), speed.frame_id, False, bytes(raw)))
            elif name == "WHEEL_SPEEDS":
                left = max(v - w * TRACK_M / 2, 0.0) * KMH
                right = max(v + w * TRACK_M / 2, 0.0) * KMH
                vals = {
                    "WHEEL_SPEED_FL": left,
                    "WHEEL_SPEED_RL": left,
                    "WHEEL_SPEED_FR": right,
                    "WHEEL_SPEED_RR": right,
                }
                out.append(
                    (
                        float(t),
                        wheels.frame_id,
                        False,
                        bytes(wheels.encode({k2: round(x, 2) for k2, x in vals.items()})),
                    )
                )
            else:
                yaw = float(np.clip(math.degrees(w), -125.0, 124.6))
                out.append((float(t), kin.frame_id, False, bytes(kin.encode({"YAW_RATE": yaw}, strict=False))))
    out.sort(key=lambda f: (f[0], f[1]))
    return out


def candump(frames_: list[tuple[float, int, bool, bytes]], start_s: float, channel: str = "can0") -> str:
    """candump -L text: ``(seconds) channel ID#DATA`` per line."""
    lines = []
    for t, can_id, ext, data in frames_:
        ident = f"{can_id:08X}" if ext else f"{can_id:03X}"
        lines.append(f"({start_s + t:.6f}) {channel} {ident}#{data.hex().upper()}\n")
    return "".join(lines)
