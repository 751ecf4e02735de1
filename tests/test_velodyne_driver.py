"""The real driver process, fed real captures over real UDP: scans equal velodyne-decoder's decode."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from datapath import test_data
from velodyne_run import reference_scans, run_driver

from drivers.velodyne_models import VLP16
from tools.replay_pcap import read_datagrams

# (file, configured model, scans velodyne-decoder makes of it)
CAPTURES = [
    ("nebula_vlp16_1673400471837873222.derived.pcap", "VLP-16", 4),
    ("rust-lidar-utils_velodyne_example.pcap", "VLP-16", 2),
    ("rust-lidar-utils_hdl32_example.pcap", "HDL-32E", 7),
    ("rust-lidar-utils_velodyne_vlp32.pcap", "HDL-32E", 2),  # an HDL-32E despite its name
]


def assert_same_scans(scans: list, ref: list[np.ndarray]) -> None:
    assert [s.xyz.shape[0] for s in scans] == [len(r) for r in ref]
    for s, r in zip(scans, ref, strict=True):
        assert np.abs(s.xyz.to_numpy() - r[:, :3]).max() <= 1e-3
        assert np.array_equal(s.ring.to_numpy(), r[:, 6].astype(np.uint8))
        assert np.array_equal(s.intensity.to_numpy(), r[:, 3].astype(np.uint8))
        assert np.allclose(s.t_offset_s.to_numpy(), r[:, 4], atol=1e-6)


@pytest.mark.parametrize(("name", "model", "n"), CAPTURES)
def test_capture_replayed_into_the_driver_equals_velodyne_decoder(
    tmp_path: Path, name: str, model: str, n: int
) -> None:
    pcap = test_data("velodyne", name)
    ref = reference_scans(pcap, model)
    assert len(ref) == n
    run = run_driver(tmp_path, [pcap], model, expect_scans=n)
    assert run.rc == 0, run.log
    assert_same_scans(run.scans, ref)
    assert [s.seq for s in run.scans] == list(range(n))
    assert all(s.clock == "host" and s.model == model for s in run.scans)  # these captures have no PPS lock
    assert run.health is not None and run.health.errors.get("gap", 0) == 0
    assert not any(k.startswith("malformed") for k in run.health.errors)
    data_packets = sum(1 for d in read_datagrams(pcap) if not d.position)
    assert sum(s.packets for s in run.scans) >= data_packets
    if "nebula" in name:
        assert {s.return_mode for s in run.scans} == {"dual"}
        rt = np.concatenate([s.return_type.to_numpy() for s in run.scans])
        assert set(np.unique(rt)) == {0, 1, 2}
    else:
        assert {s.return_mode for s in run.scans} == {"strongest"}
    if "vlp32" in name or "hdl32" in name:
        assert run.positions and run.positions[0].nmea.startswith("$GPRMC") and run.positions[0].pps == "absent"
    assert "stopped data=" in run.log  # SIGTERM ran the clean shutdown path


def test_wrong_product_byte_is_decoded_as_the_configured_vlp16(tmp_path: Path) -> None:
    pcap = test_data("velodyne", "rust-lidar-utils_velodyne_vlp16.pcap")  # a VLP-16 whose packets say HDL-32E
    run = run_driver(tmp_path, [pcap], "VLP-16", expect_scans=2)
    assert run.rc == 0
    assert "disagrees with the configured model VLP-16" in run.log
    assert run.health is not None and run.health.errors.get("model_mismatch") == 1
    assert len(run.scans) == 2
    xyz = np.concatenate([s.xyz.to_numpy() for s in run.scans]).astype(np.float64)
    ring = np.concatenate([s.ring.to_numpy() for s in run.scans])
    assert set(np.unique(ring)) <= set(range(16)) and len(np.unique(ring)) >= 15
    # the VLP-16 geometry: each ring's points lie on its cone, 2-degree steps from -15 to +15
    elev_of_ring = np.sort(VLP16.elevation_deg)
    offset_of_ring = np.asarray(VLP16.vertical_offset_m)[np.argsort(VLP16.elevation_deg)]
    for r in np.unique(ring):
        p = xyz[ring == r]
        el = np.degrees(np.arctan2(p[:, 2] - offset_of_ring[r], np.hypot(p[:, 0], p[:, 1])))
        assert np.median(el) == pytest.approx(elev_of_ring[r], abs=0.01)
        assert np.percentile(np.abs(el - elev_of_ring[r]), 99) < 0.05
    # decoded as an HDL-32E these packets would put 32 rings on HDL elevations; here half the channels repeat
    assert run.scans[1].xyz.shape[0] > 10_000


def test_malformed_packets_are_counted_and_skipped(tmp_path: Path) -> None:
    import dpkt

    from drivers.pcap_record import udp_frame

    src = test_data("velodyne", "nebula_vlp16_1673400471837873222.derived.pcap")
    rng = np.random.default_rng(1)
    bad_path = tmp_path / "corrupt.pcap"
    n_short = n_flags = 0
    with open(bad_path, "wb") as fh:
        w = dpkt.pcap.Writer(fh)
        for k, d in enumerate(read_datagrams(src)):
            w.writepkt(udp_frame(d.payload, ("192.168.1.201", 2368), ("127.0.0.1", 2368)), ts=d.ts)
            extra = []
            if k % 50 == 7:
                extra.append(d.payload[: rng.integers(1, 1206)])  # short
                n_short += 1
            if k % 50 == 19:
                extra.append(rng.integers(0, 256, 1206, dtype=np.uint8).tobytes())  # random bytes
                n_flags += 1
            if k % 50 == 33:
                b = bytearray(d.payload)
                b[100 * int(rng.integers(0, 12))] = 0x00  # one block's flag broken
                extra.append(bytes(b))
                n_flags += 1
            for e in extra:
                w.writepkt(udp_frame(e, ("192.168.1.201", 2368), ("127.0.0.1", 2368)), ts=d.ts)
    run = run_driver(tmp_path, [bad_path], "VLP-16", expect_scans=4)
    assert run.rc == 0
    assert run.health is not None
    assert run.health.errors.get("malformed_size") == n_short
    assert run.health.errors.get("malformed_flags") == n_flags
    assert run.health.errors.get("gap", 0) == 0
    assert_same_scans(run.scans, reference_scans(src, "VLP-16"))
    assert "malformed data packet" in run.log


def test_recorded_drive_replays_to_the_same_scans(tmp_path: Path) -> None:
    src = test_data("velodyne", "rust-lidar-utils_hdl32_example.pcap")  # data and position packets
    rec_dir = tmp_path / "rec"
    record = {"dir": str(rec_dir), "max_bytes": 400_000, "max_files": 20}
    first = run_driver(tmp_path, [src], "HDL-32E", expect_scans=7, label="recording", record=record)
    assert first.rc == 0
    files = sorted(rec_dir.glob("*.pcap"))
    assert len(files) >= 3 and all(f.stat().st_size <= 400_000 for f in files)
    assert not list(rec_dir.glob("*.part"))
    recorded = [d for f in files for d in read_datagrams(f)]
    original = list(read_datagrams(src))
    for position in (False, True):  # each port's stream, in order (the two ports interleave as drained)
        assert [d.payload for d in recorded if d.position == position] == [
            d.payload for d in original if d.position == position
        ]
    second = run_driver(tmp_path, files, "HDL-32E", expect_scans=7, label="replaying")
    assert_same_scans(second.scans, reference_scans(src, "HDL-32E"))
    assert len(second.positions) >= 1
