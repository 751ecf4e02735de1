"""Packet checks, gap counting, stamps, return types, and the Nebula ground truth (in-process, real data)."""

from __future__ import annotations

import datetime as dt
from pathlib import Path

import numpy as np
import pytest
from datapath import test_data
from scipy.spatial import cKDTree
from velodyne_synth import sweep

from drivers.velodyne import VelodyneDriver
from drivers.velodyne_decode import (
    GapCounter,
    PacketTail,
    packet_fault,
    resolve_hour_ns,
)
from drivers.velodyne_encode import encode_position_packet, encode_sweep
from drivers.velodyne_models import VLP16, model
from edge.config.schema import Extrinsic, LidarConfig
from edge.health import HealthTracker
from edge.messages import LidarScan
from tools.replay_pcap import read_datagrams

NEBULA = "nebula_vlp16_1673400471837873222.derived.pcap"


def lidar(model_name: str, **kw: object) -> LidarConfig:
    return LidarConfig(
        model=model_name,
        host="127.0.0.1",
        data_port=1,
        position_port=2,  # type: ignore[arg-type]
        sensor_subnet="0.0.0.0/0",
        extrinsic=Extrinsic(xyz_m=(0, 0, 0), rpy_deg=(0, 0, 0)),
        **kw,
    )


def driver(cfg: LidarConfig) -> tuple[VelodyneDriver, list[LidarScan]]:
    """The driver with no bus: the scans it sends, in a list (position messages are dropped)."""
    scans: list[LidarScan] = []
    return VelodyneDriver("roof", cfg, "p", HealthTracker(), scans.append, lambda msg: None), scans


def feed(drv: VelodyneDriver, payloads: list[tuple[bool, bytes]], t0: float = 1000.0, dt_s: float = 0.0005) -> None:
    for k, (position, p) in enumerate(payloads):
        t = t0 + k * dt_s
        (drv.on_position if position else drv.on_data)(p, ("10.0.0.2", 2368), t, int(t * 1e9))
    drv.flush_if_idle(10**19)


def read_pcd(path: Path) -> np.ndarray:
    raw = path.read_bytes()
    end = raw.index(b"DATA binary\n") + len(b"DATA binary\n")
    header = raw[:end].decode().splitlines()
    fields = dict((ln.split()[0], ln.split()[1:]) for ln in header if ln and not ln.startswith("#"))
    kinds = {("F", "4"): "<f4", ("U", "1"): "u1", ("U", "2"): "<u2", ("U", "4"): "<u4"}
    dtype = np.dtype(
        [(n, kinds[(t, s)]) for n, t, s in zip(fields["FIELDS"], fields["TYPE"], fields["SIZE"], strict=True)]
    )
    return np.frombuffer(raw, dtype=dtype, count=int(fields["POINTS"][0]), offset=end)


def test_packet_fault_names_size_and_flags() -> None:
    (good,) = encode_sweep("VLP-16", "strongest", sweep("VLP-16", "strongest", 1))
    assert packet_fault(good) is None
    assert packet_fault(good[:600]) == "size"
    assert packet_fault(good + b"\0") == "size"
    bad = bytearray(good)
    bad[700] = 0x00  # block 7's flag
    assert packet_fault(bytes(bad)) == "flags"


def test_gaps_are_counted_by_device_time_and_azimuth() -> None:
    packets = encode_sweep("HDL-32E", "dual", sweep("HDL-32E", "dual", 40))
    g = GapCounter(model("HDL-32E"))
    for k, p in enumerate(packets):
        if k not in (10, 20, 21, 22):
            g.observe(PacketTail.parse(p))
    assert (g.gaps, g.missing) == (2, 4)
    # azimuth alone: the device time steady but a jump in azimuth (e.g. a sensor that restarted its clock)
    g2 = GapCounter(model("HDL-32E"))
    tails = [PacketTail.parse(p) for p in packets]
    g2.observe(tails[0])
    t = tails[5]
    g2.observe(PacketTail(tails[0].toh_us + 276, t.return_mode, t.product, t.azimuth_first, t.azimuth_last))
    assert g2.gaps == 1


def test_real_capture_with_packets_removed_counts_the_gaps() -> None:
    data = [d.payload for d in read_datagrams(test_data("velodyne", NEBULA)) if not d.position]
    drv, _ = driver(lidar("VLP-16"))
    feed(drv, [(False, p) for k, p in enumerate(data) if k not in (100, 101, 300)])
    assert drv.gaps.gaps == 2 and drv.gaps.missing == 3
    assert drv.health.snapshot()[2]["gap"] == 2


def test_hour_is_resolved_nearest_the_reference() -> None:
    hour = 1_700_000_000 // 3600 * 3600 * 10**9
    ref = hour + 10 * 10**9  # 10 s past the hour
    assert resolve_hour_ns(5_000_000, ref) == hour + 5 * 10**9
    assert resolve_hour_ns(3_599_000_000, ref) == hour - 10**9  # 1 s before the hour: the previous hour
    assert resolve_hour_ns(1_000_000, hour + 3_599 * 10**9) == hour + 3_601 * 10**9


def test_scan_is_stamped_from_device_time_when_pps_is_locked() -> None:
    utc = dt.datetime(2024, 5, 17, 13, 0, 2, tzinfo=dt.UTC)
    f = sweep("VLP-32C", "strongest", 160, t0_us=1_500_000.0)  # 1.5 s past 13:00, about 1 rotation
    data = encode_sweep("VLP-32C", "strongest", f)
    pos = encode_position_packet(2_000_000, utc, 48.1, 11.5, pps_state="locked")
    drv, scans = driver(lidar("VLP-32C"))
    feed(drv, [(True, pos)] + [(False, p) for p in data], t0=dt.datetime(2030, 1, 1, tzinfo=dt.UTC).timestamp())
    assert scans and all(s.clock == "pps" for s in scans)
    first = scans[0]
    assert first.stamp_ns == int(utc.replace(second=1, microsecond=500_000).timestamp() * 1e9)
    assert first.device_time_us == 1_500_000
    # without a lock: host receipt time
    drv2, scans2 = driver(lidar("VLP-32C"))
    pos2 = encode_position_packet(2_000_000, utc, 48.1, 11.5, pps_state="searching")
    feed(drv2, [(True, pos2)] + [(False, p) for p in data], t0=1000.0)
    assert all(s.clock == "host" for s in scans2)
    assert scans2[0].stamp_ns == pytest.approx(1000.0005e9, abs=1e3)


def test_nebula_dual_return_matches_its_ground_truth_cloud() -> None:
    pcap = test_data("velodyne", NEBULA)
    truth = read_pcd(test_data("velodyne", "nebula_vlp16_1673400472138016708.pcd"))
    data = [d.payload for d in read_datagrams(pcap) if not d.position]
    drv, scans = driver(lidar("VLP-16", min_range_m=0.3, max_range_m=300.0))
    feed(drv, [(False, p) for p in data])
    scan = scans[3]  # the rotation starting at record 452, as nebula's test cloud
    xyz = scan.xyz.to_numpy().astype(np.float64)
    gt = np.stack([truth["x"], truth["y"], truth["z"]], axis=1).astype(np.float64)
    d_gt, _ = cKDTree(xyz).query(gt)
    d_us, _ = cKDTree(gt).query(xyz)
    median = float(np.median(d_gt))
    print(
        f"nebula VLP-16 dual: {len(xyz)} points vs {len(gt)}; median NN {median * 1000:.2f} mm "
        f"(ours->truth {np.median(d_us) * 1000:.2f} mm, p95 {np.percentile(d_gt, 95) * 1000:.2f} mm)"
    )
    assert median <= 0.01
    assert abs(len(xyz) - len(gt)) / len(gt) < 0.02
    # nebula has no vertical offsets: with them removed the clouds agree to the 2 mm range unit
    offs = np.asarray(VLP16.vertical_offset_m)[np.argsort(VLP16.elevation_deg)]
    xyz_nominal = xyz - np.c_[np.zeros((len(xyz), 2)), offs[scan.ring.to_numpy()]]
    assert float(np.median(cKDTree(xyz_nominal).query(gt)[0])) < 0.002
