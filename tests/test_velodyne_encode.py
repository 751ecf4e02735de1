"""The packet encoder: velodyne-decoder decodes what it writes back to the input points (within quantisation)."""

from __future__ import annotations

import datetime as dt
import re

import numpy as np
import pytest
import velodyne_decoder as vd
from scipy.spatial import cKDTree
from velodyne_synth import expected_points, sweep

from drivers.velodyne_decode import packet_fault, parse_position, reference_config
from drivers.velodyne_encode import Firings, encode_position_packet, encode_sweep, gprmc
from drivers.velodyne_models import MODELS, model

ANGLE_TOL_DEG = 0.012  # block azimuths and interpolated azimuths are both rounded to 0.01 degree


def decode_all(model_name: str, packets: list[bytes]) -> np.ndarray:
    dec = vd.StreamDecoder(reference_config(model_name, 0.0, 0.1, 200.0))
    out = [r[1] for p in packets if (r := dec.decode(0.0, p)) is not None]
    if (r := dec.finish()) is not None:
        out.append(r[1])
    return np.concatenate(out)


def assert_round_trip(model_name: str, xyz: np.ndarray, rq: np.ndarray, pts: np.ndarray) -> None:
    m = model(model_name)
    assert len(pts) == len(xyz)
    dist, _ = cKDTree(pts[:, :3].astype(np.float64)).query(xyz)
    tol = m.distance_unit_m / 2 + rq * np.radians(ANGLE_TOL_DEG) + 5e-5 * rq + 1e-4
    assert np.all(dist <= tol), f"worst excess {np.max(dist - tol):.4f} m"


@pytest.mark.parametrize("model_name", sorted(MODELS))
@pytest.mark.parametrize("mode", ["strongest", "last"])
def test_single_return_round_trip(model_name: str, mode: str) -> None:
    f = sweep(model_name, mode, packets=40, seed=len(model_name) + len(mode))  # type: ignore[arg-type]
    packets = encode_sweep(model_name, mode, f)  # type: ignore[arg-type]
    assert len(packets) == 40 and all(len(p) == 1206 and packet_fault(p) is None for p in packets)
    assert packets[0][1204] == {"strongest": 0x37, "last": 0x38}[mode]
    pts = decode_all(model_name, packets)
    xyz, rq = expected_points(model_name, f)
    assert_round_trip(model_name, xyz, rq, pts)
    assert set(np.unique(pts[:, 6]).astype(int)) <= set(range(model(model_name).lasers))


@pytest.mark.parametrize("model_name", sorted(MODELS))
def test_dual_return_round_trip(model_name: str) -> None:
    f = sweep(model_name, "dual", packets=40, seed=7)
    packets = encode_sweep(model_name, "dual", f)
    assert packets[0][1204] == 0x39
    pts = decode_all(model_name, packets)
    xyz1, r1 = expected_points(model_name, f)
    xyz2, r2 = expected_points(model_name, f, second=True)
    # identical returns decode to one point of type 3 ("both"), the others to one point each
    both = pts[:, 7] == 3
    first = np.vstack([xyz1, xyz2])
    rq = np.concatenate([r1, r2])
    dist, _ = cKDTree(pts[:, :3].astype(np.float64)).query(first)
    tol = model(model_name).distance_unit_m / 2 + rq * np.radians(ANGLE_TOL_DEG) + 5e-5 * rq + 1e-4
    assert np.all(dist <= tol)
    u1 = np.rint(np.asarray(f.range_m) / model(model_name).distance_unit_m)
    u2 = np.rint(np.asarray(f.range2_m) / model(model_name).distance_unit_m)
    n_both = int(np.sum((u1 == u2) & (u1 > 0)))
    assert int(both.sum()) == n_both
    assert len(pts) == len(xyz1) + len(xyz2) - n_both


def test_packet_layout_is_byte_exact() -> None:
    m = model("HDL-32E")
    n = m.firings_per_packet("strongest")
    r = np.zeros((n, 32))
    r[0, 5] = 10.0  # 5000 units of 2 mm
    inten = np.zeros((n, 32), dtype=int)
    inten[0, 5] = 77
    f = Firings(np.full(n, 123.45), 3_599_999_000.0 + np.arange(n) * m.sequence_us, r, inten)
    (p,) = encode_sweep("HDL-32E", "strongest", f)
    assert p[0:2] == b"\xff\xee" and p[2:4] == (12345).to_bytes(2, "little")
    assert p[4 + 5 * 3 : 4 + 5 * 3 + 3] == (5000).to_bytes(2, "little") + bytes([77])
    assert p[1200:1204] == (3_599_999_000).to_bytes(4, "little") and p[1204:] == b"\x37\x21"


def test_bad_firings_are_refused_with_a_reason() -> None:
    f = sweep("VLP-16", "strongest", packets=1)
    with pytest.raises(ValueError, match="multiple of 24"):
        encode_sweep("VLP-16", "strongest", Firings(f.azimuth_deg[:5], f.time_us[:5], f.range_m[:5], f.intensity[:5]))
    with pytest.raises(ValueError, match="range2_m is required"):
        encode_sweep("VLP-16", "dual", sweep("VLP-16", "strongest", packets=1))
    with pytest.raises(ValueError, match="unknown Velodyne model"):
        encode_sweep("HDL-64E", "strongest", f)


def test_position_packet_is_read_by_velodyne_decoder_and_the_driver() -> None:
    utc = dt.datetime(2024, 5, 17, 13, 45, 12, 500000, tzinfo=dt.UTC)
    toh = (45 * 60 + 12) * 1_000_000 + 500_000
    p = encode_position_packet(toh, utc, 52.5200, -13.4050, pps_state="locked")
    assert len(p) == 512
    t = vd.TelemetryPacket(p)
    assert t.usec_since_toh == toh
    assert "LOCKED" in str(t.pps_status).upper()
    assert t.nmea_sentence.startswith("$GPRMC,134512.50,A,5231.2000,N,01324.3000,W")
    lon, lat, _alt = t.gps_position
    assert lat == pytest.approx(52.52, abs=1e-6) and lon == pytest.approx(-13.405, abs=1e-6)
    pos = parse_position(p)
    assert (pos.toh_us, pos.pps) == (toh, "locked")
    assert pos.utc_ns == int(utc.timestamp() * 1e9)
    body, check = re.match(r"\$(.*)\*([0-9A-F]{2})$", gprmc(utc, 1.0, 2.0)).groups()  # type: ignore[union-attr]
    x = 0
    for c in body.encode():
        x ^= c
    assert f"{x:02X}" == check


def test_model_tables_equal_velodyne_decoders_calibrations() -> None:
    builtin = {str(k).rsplit(".", 1)[-1]: v.to_string() for k, v in vd.Calibration.default_calibs.items()}
    for name, m in MODELS.items():
        text = builtin[name.replace("-", "")]
        vert = np.radians(m.elevation_deg)
        rot = -np.radians(m.azimuth_offset_deg)
        assert np.allclose([float(v) for v in re.findall(r"vert_correction: (\S+)", text)], vert, atol=2e-6)
        assert np.allclose([float(v) for v in re.findall(r"rot_correction: (\S+)", text)], rot, atol=2e-6)
        assert np.allclose(
            [float(v) for v in re.findall(r"vert_offset_correction: (\S+)", text)], m.vertical_offset_m, atol=1e-7
        )
        assert float(re.findall(r"distance_resolution: (\S+)", text)[0]) == pytest.approx(m.distance_unit_m)
