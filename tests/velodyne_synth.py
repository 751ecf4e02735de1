"""Synthetic Velodyne sweeps for the tests: firings at a steady rotation rate and the points they should decode to."""

from __future__ import annotations

import numpy as np

from drivers.velodyne_encode import Firings
from drivers.velodyne_models import ReturnMode, model


def sweep(
    model_name: str,
    mode: ReturnMode,
    packets: int,
    seed: int = 0,
    hz: float = 10.0,
    az0_deg: float = 10.0,
    t0_us: float = 1_000_000.0,
) -> Firings:
    """``packets`` packets' worth of firings with random ranges (1..60 m, some missing) and intensities."""
    m = model(model_name)
    rng = np.random.default_rng(seed)
    n = packets * m.firings_per_packet(mode)
    t = t0_us + np.arange(n) * m.sequence_us
    az = az0_deg + 360.0 * hz * (t - t0_us) * 1e-6

    def ranges() -> np.ndarray:
        r = rng.uniform(1.0, 60.0, (n, m.lasers))
        r[rng.random((n, m.lasers)) < 0.1] = 0.0
        return r

    r1 = ranges()
    i1 = rng.integers(0, 256, (n, m.lasers))
    if mode != "dual":
        return Firings(az, t, r1, i1)
    r2 = ranges()
    same = rng.random((n, m.lasers)) < 0.5
    r2[same] = r1[same]
    i2 = np.where(same, i1, rng.integers(0, 256, (n, m.lasers)))
    return Firings(az, t, r1, i1, r2, i2)


def expected_points(
    model_name: str, f: Firings, hz: float = 10.0, second: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    """(P, 3) points and (P,) ranges that the firings' returns (the second when ``second``) lie at."""
    m = model(model_name)
    r = np.asarray(f.range2_m if second else f.range_m, dtype=np.float64)
    units = np.rint(r / m.distance_unit_m)
    rq = units * m.distance_unit_m
    rate_deg_per_us = 360.0 * hz * 1e-6
    az = (
        np.asarray(f.azimuth_deg)[:, None]
        + rate_deg_per_us * m.laser_offset_us()[None, :]
        + np.asarray(m.azimuth_offset_deg)[None, :]
    )
    e = np.radians(np.broadcast_to(np.asarray(m.elevation_deg)[None, :], r.shape))
    vo = np.asarray(m.vertical_offset_m)[None, :]
    a = np.radians(az)
    xy = rq * np.cos(e)
    xyz = np.stack([xy * np.cos(a), -xy * np.sin(a), rq * np.sin(e) + vo], axis=-1)
    keep = units > 0
    return xyz[keep], rq[keep]
