"""Simulated GNSS receiver: 10 Hz RMC, GGA, VTG and GST with a realistic error, as NMEA 0183 text.

Error: a first-order Gauss-Markov bias per horizontal axis (sigma 0.5 m, tau 60 s: the slow wander of an
autonomous fix) plus white noise (sigma 0.15 m). Outages (start_s, end_s) give RMC status V and GGA quality 0
without a position. Each epoch's sentences carry the epoch's UTC; :func:`rebase_line` moves a sentence to
another time (what `sim play` does to rebase to the wall clock), recomputing its checksum.
"""

from __future__ import annotations

import datetime as dt
import math

import numpy as np

from tools.sim.geo import Anchor
from tools.sim.vehicle import Trajectory

RATE_HZ = 10.0
BIAS_SIGMA_M = 0.5
BIAS_TAU_S = 60.0
WHITE_SIGMA_M = 0.15
KNOTS = 1.943844  # knots per m/s
GEOID_SEP_M = -33.0


def checksum(body: str) -> str:
    c = 0
    for ch in body.encode("ascii"):
        c ^= ch
    return f"{c:02X}"


def sentence(body: str) -> str:
    return f"${body}*{checksum(body)}\r\n"


def _lat(v: float) -> str:
    a = abs(v)
    d = int(a)
    return f"{d:02d}{(a - d) * 60:010.7f},{'N' if v >= 0 else 'S'}"


def _lon(v: float) -> str:
    a = abs(v)
    d = int(a)
    return f"{d:03d}{(a - d) * 60:010.7f},{'E' if v >= 0 else 'W'}"


def _hms(t: dt.datetime) -> str:
    return t.strftime("%H%M%S") + f".{t.microsecond // 10000:02d}"


def epoch_times(duration_s: float) -> np.ndarray:
    return np.arange(0.0, duration_s, 1.0 / RATE_HZ)


def antenna_track(traj: Trajectory, antenna_xyz: tuple[float, float, float], times: np.ndarray) -> np.ndarray:
    """(N, 3) true antenna position in local ENU."""
    pose = traj.pose(times)
    r = pose.rotation()
    return np.stack([pose.x, pose.y, pose.z], axis=1) + r @ np.asarray(antenna_xyz, dtype=np.float64)


def errors(n: int, seed: int) -> np.ndarray:
    """(n, 2) east/north position error at RATE_HZ."""
    rng = np.random.default_rng([seed, 0x6755])
    phi = math.exp(-1.0 / RATE_HZ / BIAS_TAU_S)
    q = BIAS_SIGMA_M * math.sqrt(1 - phi * phi)
    bias = np.zeros((n, 2))
    bias[0] = rng.normal(0, BIAS_SIGMA_M, 2)
    steps = rng.normal(0, q, (n, 2))
    for i in range(1, n):
        bias[i] = phi * bias[i - 1] + steps[i]
    return bias + rng.normal(0, WHITE_SIGMA_M, (n, 2))


def render(
    traj: Trajectory,
    anchor: Anchor,
    antenna_xyz: tuple[float, float, float],
    start: dt.datetime,
    seed: int,
    outages: tuple[tuple[float, float], ...] = (),
) -> tuple[str, np.ndarray]:
    """(the NMEA text, (N, 3) array of t, reported lat, reported lon)."""
    times = epoch_times(traj.duration_s)
    truth = antenna_track(traj, antenna_xyz, times)
    err = errors(times.size, seed)
    meas = truth[:, :2] + err
    lat, lon = anchor.to_latlon(meas[:, 0], meas[:, 1])
    pose = traj.pose(times)
    out: list[str] = []
    for i, t in enumerate(times):
        utc = start + dt.timedelta(microseconds=round(t * 1e6))
        hms = _hms(utc)
        dmy = utc.strftime("%d%m%y")
        kn = float(pose.speed[i]) * KNOTS
        course = (90.0 - math.degrees(float(pose.yaw[i]))) % 360.0
        alt = anchor.alt_m + float(truth[i, 2])
        lost = any(a <= t < b for a, b in outages)
        if lost:
            out.append(sentence(f"GPRMC,{hms},V,,,,,,,{dmy},,,N"))
            out.append(sentence(f"GPGGA,{hms},,,,,0,00,99.9,,M,,M,,"))
            out.append(sentence("GPVTG,,T,,M,,N,,K,N"))
            continue
        la, lo = _lat(float(lat[i])), _lon(float(lon[i]))
        out.append(sentence(f"GPRMC,{hms},A,{la},{lo},{kn:.3f},{course:.2f},{dmy},,,A"))
        out.append(sentence(f"GPGGA,{hms},{la},{lo},1,12,0.8,{alt - GEOID_SEP_M:.2f},M,{GEOID_SEP_M:.1f},M,,"))
        out.append(sentence(f"GPVTG,{course:.2f},T,,M,{kn:.3f},N,{kn * 1.852:.3f},K,A"))
        sig = math.hypot(BIAS_SIGMA_M, WHITE_SIGMA_M)
        out.append(sentence(f"GPGST,{hms},{sig:.2f},{sig:.2f},{sig:.2f},0.0,{sig:.2f},{sig:.2f},{sig * 1.5:.2f}"))
    return "".join(out), np.stack([times, lat, lon], axis=1)


def rebase_line(line: str, offset: dt.timedelta) -> str:
    """The sentence with its UTC time (and RMC date) moved by offset, with a fresh checksum."""
    body = line.strip().lstrip("$").split("*")[0]
    f = body.split(",")
    kind = f[0][2:]
    if kind in ("RMC", "GGA", "GST") and f[1]:
        base = dt.datetime.strptime(f[1], "%H%M%S.%f").replace(tzinfo=dt.UTC)
        if kind == "RMC" and f[9]:
            d = dt.datetime.strptime(f[9], "%d%m%y").replace(tzinfo=dt.UTC)
            base = base.replace(year=d.year, month=d.month, day=d.day)
            t = base + offset
            f[9] = t.strftime("%d%m%y")
        else:
            t = base + offset
        f[1] = _hms(t)
    return sentence(",".join(f))
