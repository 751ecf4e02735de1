"""The fusion pipeline on simulated sweeps (in process): detection, robustness cases, odometry, map, ground."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import msgspec
import numpy as np
import pytest

from edge.config import Config, load_config, shipped_config_path
from edge.messages import LidarScan, Observation
from services.fusion_pipeline.background import road_surface
from services.fusion_pipeline.egomotion import Odometry
from services.fusion_pipeline.ground import mount_from_sensor_points
from services.fusion_pipeline.local_map import LocalMap
from services.fusion_pipeline.pipeline import FusionPipeline
from tools.eval_fusion import drop_scan_packets
from tools.fusion_sim import SimDrive, SimStep
from tools.sim import matcher, truth
from tools.sim.placed import placed_by_truth
from tools.sim.scenario import random_scenario


@pytest.fixture(scope="module")
def drive() -> tuple[SimDrive, list[SimStep]]:
    cfg = load_config(shipped_config_path())
    d = SimDrive(random_scenario(3, 7, 30.0, length_m=60.0), cfg)
    return d, list(d.steps())


def _run(
    d: SimDrive,
    steps: list[SimStep],
    *,
    mutate_scan: Callable[[LidarScan], LidarScan] | None = None,
    skip_speed: Callable[[float], bool] | None = None,
    cfg: Config | None = None,
) -> tuple[list[dict[str, Any]], FusionPipeline]:
    pipe = FusionPipeline.from_config(cfg or d.cfg)
    found: list[dict[str, Any]] = []
    for st in steps:
        for s in st.speeds:
            t = (s.stamp_ns - d.start_ns) / 1e9
            if skip_speed is None or not skip_speed(t):
                pipe.on_speed(s)
        for f in st.fixes:
            pipe.on_fix(f)
        scan = mutate_scan(st.scan) if mutate_scan else st.scan
        found += _finals(d, pipe.on_scan(scan))
    return found, pipe


def _finals(d: SimDrive, observations: list[Observation]) -> list[dict[str, Any]]:
    """The final observations placed in the world with the drive's true trajectory (matcher's found items)."""
    return placed_by_truth(d.scenario, observations, "fusion", d.start_ns / 1e9, d.pose)


def _recall(d: SimDrive, found: list[dict[str, Any]]) -> tuple[int, int, int]:
    """(matched goal-class potholes, goal-class truth, false positives against the whole truth)."""
    tr = truth.build(d.surface)
    fp = matcher.match(tr, found).false_positives
    tr["potholes"] = [p for p in tr["potholes"] if p["depth_max_m"] >= 0.025 and p["diameter_m"] >= 0.3]
    r = matcher.match(tr, found)
    return len(r.pairs), r.truth, fp


def test_finds_and_measures_the_potholes_of_a_drive(drive: tuple[SimDrive, list[SimStep]]) -> None:
    d, steps = drive
    found, pipe = _run(d, steps)
    matched, n_truth, fp = _recall(d, found)
    # the drain grate (a 20 mm recess, 0.9 x 0.4 m) of this drive reads 22-25 mm deep: it is told from a pothole
    # by its brightness (metal), below
    assert n_truth >= 1 and matched == n_truth and fp == 0
    assert pipe.counters.rejected.get("bright", 0) >= 1
    tr = truth.build(d.surface)
    r = matcher.match(tr, found)
    for p in r.pairs:
        assert p.position_err_m < 0.3
        assert p.depth_err_m is not None and abs(p.depth_err_m) < max(0.015, 0.35 * p.depth_true_m)
    assert pipe.counters.final == len(found) and pipe.counters.provisional >= 1


@pytest.fixture(scope="module")
def drain_drive() -> tuple[SimDrive, list[SimStep]]:
    """A drive whose lane-edge drain grate reads 22-25 mm deep (above the report floor)."""
    cfg = load_config(shipped_config_path())
    d = SimDrive(random_scenario(3, 1, 30.0, length_m=60.0), cfg)
    return d, list(d.steps())


def test_a_drain_grate_is_told_from_a_pothole_by_its_brightness(drain_drive: tuple[SimDrive, list[SimStep]]) -> None:
    """The grate (metal, returning ~2.4 x the asphalt's intensity) is rejected as bright; with the test off
    ([fusion].metal_brightness = 0) the same drive reports it as a pothole, and finds the same potholes."""
    d, steps = drain_drive
    tr = truth.build(d.surface)
    found, pipe = _run(d, steps)
    r = matcher.match(tr, found)
    assert r.false_positives == 0 and pipe.counters.rejected.get("bright", 0) >= 1
    off = msgspec.structs.replace(d.cfg, fusion=msgspec.structs.replace(d.cfg.fusion, metal_brightness=0.0))
    found_off, pipe_off = _run(d, steps, cfg=off)
    r_off = matcher.match(tr, found_off)
    assert r_off.false_positives_by_kind.get("drain", 0) >= 1
    assert pipe_off.counters.rejected.get("bright", 0) == 0
    assert {p.truth_id for p in r_off.pairs} == {p.truth_id for p in r.pairs} and len(r.pairs) >= 2


def test_missing_packets_still_find_them(drive: tuple[SimDrive, list[SimStep]]) -> None:
    d, steps = drive
    rng = np.random.default_rng(3)
    found, _pipe = _run(d, steps, mutate_scan=lambda s: drop_scan_packets(s, 0.1, rng))
    matched, n_truth, fp = _recall(d, found)
    assert matched == n_truth and fp <= 1


def test_speed_dropout_falls_back_to_gnss(drive: tuple[SimDrive, list[SimStep]]) -> None:
    d, steps = drive
    found, pipe = _run(d, steps, skip_speed=lambda t: 2.0 <= t < 4.0)
    assert pipe.odo.counters.gnss_used >= 10
    matched, n_truth, _fp = _recall(d, found)
    assert matched == n_truth


def test_lidar_clock_minutes_off_is_reported_and_survived(drive: tuple[SimDrive, list[SimStep]]) -> None:
    d, steps = drive
    off = 300 * 10**9
    found, pipe = _run(
        d, steps, mutate_scan=lambda s: msgspec.structs.replace(s, stamp_ns=s.stamp_ns + off, clock="device")
    )
    assert pipe.counters.clock_mismatch == len(steps)
    assert pipe.lidar_clock == "device"
    matched, n_truth, _ = _recall(d, found)
    assert matched == n_truth


def test_a_lagging_service_is_not_a_clock_mismatch(drive: tuple[SimDrive, list[SimStep]]) -> None:
    """Scans handled 2.5 s after they arrived (a busy CPU, scans queued) while the speed samples are drained up
    to now: the stamps are right, only late; receipt times tell the lag from a clock that is off."""
    d, steps = drive
    lag = 25  # sweeps (2.5 s)
    pipe = FusionPipeline.from_config(d.cfg)
    found = 0

    def rx(stamp_ns: int) -> int:  # host receipt: 3 ms after the measurement, on an arbitrary monotonic origin
        return stamp_ns - d.start_ns + 3_000_000 + 10**12

    for i in range(len(steps) + lag):
        if i < len(steps):
            for s in steps[i].speeds:
                pipe.on_speed(msgspec.structs.replace(s, recv_mono_ns=rx(s.stamp_ns)))
        if i >= lag:
            sc = steps[i - lag].scan
            end = sc.stamp_ns + round(float(sc.t_offset_s.to_numpy().max()) * 1e9)
            obs = pipe.on_scan(msgspec.structs.replace(sc, recv_mono_ns=rx(end)))
            found += sum(1 for o in obs if o.status == "final")
    assert pipe.counters.clock_mismatch == 0
    assert found >= 1


def test_a_service_catching_up_on_queued_scans_skips_no_road(drive: tuple[SimDrive, list[SimStep]]) -> None:
    """A loaded CPU: scans queue for 1.5 s and are then processed in one burst, while the speed samples were
    drained as they came (the odometry runs ahead of the sweeps). The bands follow each sweep's own travel, so
    every stretch of road is still examined; judged by the newest speed sample they would run once a burst."""
    d, steps = drive
    pipe = FusionPipeline.from_config(d.cfg)
    found: list[dict[str, Any]] = []
    queued: list[LidarScan] = []
    for i, st in enumerate(steps):
        for s in st.speeds:
            pipe.on_speed(s)
        for f in st.fixes:
            pipe.on_fix(f)
        queued.append(st.scan)
        if len(queued) == 15 or i == len(steps) - 1:
            for sc in queued:
                found += _finals(d, pipe.on_scan(sc))
            queued.clear()
    in_order, _ = _run(d, steps)
    matched, n_truth, _fp = _recall(d, found)
    assert n_truth >= 1 and matched == n_truth
    assert len(found) == len(in_order)


def test_bad_scan_is_counted_not_fatal(drive: tuple[SimDrive, list[SimStep]]) -> None:
    d, steps = drive
    pipe = FusionPipeline.from_config(d.cfg)
    for s in steps[0].speeds:
        pipe.on_speed(s)
    bad: LidarScan = msgspec.structs.replace(steps[0].scan, t_offset_s=steps[0].scan.ring)  # wrong length/type
    bad = msgspec.structs.replace(bad, xyz=msgspec.structs.replace(bad.xyz, shape=(bad.xyz.shape[0] * 3,)))
    assert pipe.on_scan(bad) == []
    assert pipe.counters.bad_scan == 1 and pipe.errors and pipe.errors[0][0] == "bad_scan"


def test_mount_from_flat_road_recovers_the_extrinsic(drive: tuple[SimDrive, list[SimStep]]) -> None:
    _d, steps = drive
    est = mount_from_sensor_points([s.scan.xyz.to_numpy() for s in steps[:10]])
    assert est.height_m == pytest.approx(1.9, abs=0.03)
    assert est.pitch_deg == pytest.approx(15.0, abs=0.4)
    assert abs(est.roll_deg) < 0.5


def test_odometry_integrates_a_circle_and_uses_gnss_only_when_can_is_silent() -> None:
    odo = Odometry()
    v, w = 10.0, 0.1
    for k in range(201):  # 4 s at 50 Hz
        odo.add_speed(k * 20_000_000, v, w)
    x, y, yaw = odo.pose_at(4_000_000_000)
    r = v / w
    assert yaw[0] == pytest.approx(0.4, abs=1e-6)
    assert x[0] == pytest.approx(r * math.sin(0.4), abs=0.01)
    assert y[0] == pytest.approx(r * (1 - math.cos(0.4)), abs=0.01)
    assert not odo.add_gnss(4_010_000_000, 12.0, 0.0)  # CAN is fresh: ignored
    assert odo.add_gnss(4_500_000_000, 12.0, 0.0) and odo.source == "gnss"
    assert not odo.add_speed(4_400_000_000, 10.0, 0.0)  # out of order
    assert odo.counters.out_of_order == 1


def test_local_map_accumulates_sums_and_evicts() -> None:
    m = LocalMap(0.05, 40.0)
    x = np.array([0.01, 0.02, 0.07, 10.0])
    m.add(x, np.zeros(4), np.array([0.1, 0.3, 0.5, 0.0]))
    w = m.window(0, 0, 3, 1)
    assert w.count[:, 0].tolist() == [2, 1, 0]
    assert w.mean[0, 0] == pytest.approx(0.2) and w.std[0, 0] == pytest.approx(0.1)
    assert not w.observed[2, 0]
    assert m.evict(200.0, 0.0) == 2 and not m.tiles  # tiles of 128 cells (6.4 m): x = 10 m is the second


def test_sliding_planes_hold_a_crown_and_find_a_bowl() -> None:
    step = 0.05
    xs, ys = np.meshgrid(np.arange(120) * step, np.arange(120) * step - 3.0, indexing="ij")
    road = -0.02 * np.abs(ys) + 0.01 * xs
    bowl = np.where(np.hypot(xs - 3.0, ys - 0.8) < 0.3, 0.05, 0.0)
    mean = road - bowl + np.random.default_rng(1).normal(0, 0.002, road.shape)
    bg, _ = road_surface(mean, np.full(mean.shape, 5), step)
    resid = mean - bg
    inside = np.hypot(xs - 3.0, ys - 0.8) < 0.2
    far = np.hypot(xs - 3.0, ys - 0.8) > 0.6
    assert np.nanmedian(resid[inside]) == pytest.approx(-0.05, abs=0.005)
    assert np.nanpercentile(resid[far], 1) > -0.008  # the crown never reads as a hole
