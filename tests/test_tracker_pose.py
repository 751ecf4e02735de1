"""Pose: interpolation between fixes, lever arm, heading, and a 10 s GNSS outage bridged by dead reckoning."""

from __future__ import annotations

import math

import pytest
from tracker_sim import FRAME, fix

from edge.messages import GnssFix
from services.tracking.geodesy import LocalFrame
from services.tracking.pose import PoseEstimator

S = 1_000_000_000


def test_enu_round_trip_is_sub_millimetre() -> None:
    f = LocalFrame(47.3, 8.5, 400.0)
    for e, n in [(0, 0), (1234.5, -987.6), (-5000, 3000)]:
        lat, lon, h = f.to_wgs84(e, n, 0.0)
        e2, n2, u2 = f.to_enu(lat, lon, h)
        assert abs(e2 - e) < 1e-3 and abs(n2 - n) < 1e-3 and abs(u2) < 1e-3


def test_interpolated_pose_removes_the_lever_arm() -> None:
    pe = PoseEstimator((1.0, 0.0), frame=FRAME)
    pe.add_fix(fix(0, 0.0, 10.0))
    pe.add_fix(fix(S, 10.0, 10.0))
    p = pe.pose_at(S // 2)
    assert p is not None and p.georef == "gnss"
    assert p.north_m == pytest.approx(5.0, abs=0.01) and p.east_m == pytest.approx(0.0, abs=0.01)
    assert p.heading_rad == pytest.approx(0.0, abs=1e-6) and p.sigma_m == pytest.approx(0.5)
    # a point 8 m ahead, 1 m left of the vehicle is 8 m further north and 1 m west
    e, n = p.to_enu(8.0, 1.0)
    assert (e, n) == (pytest.approx(-1.0, abs=0.01), pytest.approx(13.0, abs=0.01))
    assert p.to_vehicle(e, n) == (pytest.approx(8.0), pytest.approx(1.0))


def test_heading_from_successive_positions_when_slow() -> None:
    pe = PoseEstimator((0.0, 0.0))
    lat0, lon0 = 52.0, 13.0
    f = LocalFrame(lat0, lon0)
    for i in range(3):  # 0.8 m/s east: too slow for course over ground, positions give the heading
        lat, lon, _ = f.to_wgs84(0.8 * i, 0.0)
        pe.add_fix(
            GnssFix(
                stamp_ns=i * S,
                recv_mono_ns=0,
                seq=i,
                source="t",
                utc_ns=i * S,
                valid=True,
                mode=3,
                quality="gps",
                lat_deg=lat,
                lon_deg=lon,
                speed_mps=0.8,
                course_deg=200.0,
            )
        )
    p = pe.pose_at(2 * S)
    assert p is not None and p.heading_rad == pytest.approx(math.pi / 2, abs=0.01)


def test_ten_second_outage_is_bridged_by_dead_reckoning_with_growing_sigma() -> None:
    pe = PoseEstimator((1.0, 0.0), frame=FRAME, max_fix_gap_s=1.5)
    v = 15.0
    for i in range(11):  # fixes for 1 s, then none for 10 s
        pe.add_fix(fix(i * S // 10, v * i / 10, v))
    for i in range(0, 111):  # CAN speed at 10 Hz throughout, a slight left turn after the outage starts
        pe.add_speed(i * S // 10, v, 0.0)
    sigmas = []
    for t_s in (2.0, 5.0, 11.0):
        p = pe.pose_at(int(t_s * S))
        assert p is not None and p.georef == "dead_reckoning"
        assert p.north_m == pytest.approx(v * t_s, abs=0.05)
        sigmas.append(p.sigma_m)
    assert sigmas[0] > 0.5 and sigmas == sorted(sigmas) and sigmas[-1] > 2.0
    # a fix after the outage: interpolation is refused across the gap, but the fix itself places it
    pe.add_fix(fix(12 * S, v * 12, v))
    p = pe.pose_at(12 * S)
    assert p is not None and p.georef == "gnss" and p.sigma_m == pytest.approx(0.5)


def test_yaw_rate_turns_the_dead_reckoned_path() -> None:
    pe = PoseEstimator((0.0, 0.0), frame=FRAME)
    pe.add_fix(fix(0, -1.0, 10.0))  # antenna x is 1 m in the sim fix helper; lever arm 0 here
    w = math.radians(9.0)  # 9 deg/s to the left for 10 s: a quarter circle
    pe.add_speed(0, 10.0, w)
    p = pe.pose_at(10 * S)
    assert p is not None
    r = 10.0 / w
    assert p.heading_rad == pytest.approx(-math.pi / 2, abs=1e-6)
    assert p.east_m == pytest.approx(-r, abs=0.05) and p.north_m == pytest.approx(r, abs=0.05)


def test_no_position_fix_is_rejected_and_counted() -> None:
    pe = PoseEstimator()
    assert not pe.add_fix(
        GnssFix(stamp_ns=0, recv_mono_ns=0, seq=0, source="t", utc_ns=0, valid=False, mode=1, quality="none")
    )
    assert pe.rejected_fixes == 1 and pe.pose_at(0) is None
