"""The simulated LiDAR, GNSS and CAN: round trips through the reference decoders, physics and determinism."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import cantools
import numpy as np
import pynmea2
import pytest
import velodyne_decoder as vd

from drivers.can_decode import ToyotaDecoder, load_dbc, toyota_checksum
from drivers.velodyne_decode import reference_config
from edge.config import load_config
from edge.config.schema import Config
from tools.sim.lidar import LidarSim
from tools.sim.pcap import read_udp
from tools.sim.render import render
from tools.sim.scenario import Scenario, from_dict
from tools.sim.surface import Surface
from tools.sim.vehicle import Trajectory, rpy_matrix

ROOT = Path(__file__).resolve().parent.parent
SENSORS = ("truth", "gnss", "can", "lidar")


def small(**vehicle: object) -> Scenario:
    return from_dict(
        {
            "scenario": {"name": "small", "seed": 3},
            "road": {"length_m": 25.0, "grade": 0.0, "cross_slope": 0.0},
            "vehicle": {"speed_mph": 20.0, "wander_m": 0.0, **vehicle},
            "potholes": [{"s_m": 9.0, "t_m": -1.8, "length_m": 1.0, "width_m": 0.8, "depth_m": 0.08, "id": "big"}],
            "distractors": [
                {"kind": "manhole", "s_m": 14.0, "t_m": -1.8, "length_m": 0.6, "width_m": 0.6, "height_m": -0.008}
            ],
        }
    )


@pytest.fixture(scope="module")
def cfg() -> Config:
    return load_config(str(ROOT / "edge" / "data" / "sim-vehicle.toml"))


@pytest.fixture(scope="module")
def drives(tmp_path_factory: pytest.TempPathFactory, cfg: Config) -> tuple[Path, Path]:
    a = tmp_path_factory.mktemp("a")
    b = tmp_path_factory.mktemp("b")
    render(small(), cfg, a, SENSORS)
    render(small(), cfg, b, SENSORS)
    return a, b


def test_same_seed_gives_byte_identical_files(drives: tuple[Path, Path], cfg: Config, tmp_path: Path) -> None:
    a, b = drives
    for name in ("lidar.pcap", "gps.nmea", "can.log", "truth.json", "drive.json"):
        assert (a / name).read_bytes() == (b / name).read_bytes(), name
    render(replace(small(), seed=4), cfg, tmp_path, SENSORS)
    assert (tmp_path / "gps.nmea").read_bytes() != (a / "gps.nmea").read_bytes()
    assert (tmp_path / "lidar.pcap").read_bytes() != (a / "lidar.pcap").read_bytes()


def test_nmea_parses_with_valid_checksums(drives: tuple[Path, Path]) -> None:
    lines = (drives[0] / "gps.nmea").read_bytes().decode("ascii").split("\r\n")
    lines = [x for x in lines if x]
    kinds: dict[str, int] = {}
    for line in lines:
        msg = pynmea2.parse(line, check=True)
        kinds[msg.sentence_type] = kinds.get(msg.sentence_type, 0) + 1
    n = kinds["RMC"]
    assert kinds == {"RMC": n, "GGA": n, "VTG": n, "GST": n}
    rmc = [pynmea2.parse(x) for x in lines if x.startswith("$GPRMC")]
    assert n == pytest.approx(2.8 * 10, abs=2)  # 25 m at 20 mph, 10 Hz
    dt = (rmc[1].datetime - rmc[0].datetime).total_seconds()
    assert dt == pytest.approx(0.1)
    assert rmc[5].spd_over_grnd * 0.514444 == pytest.approx(20 * 0.44704, rel=0.01)
    assert abs(rmc[0].latitude - 39.1361) < 1e-4 and abs(rmc[0].longitude + 84.5186) < 1e-4


def test_can_frames_decode_with_cantools(drives: tuple[Path, Path]) -> None:
    db = load_dbc("builtin:toyota")
    dec = ToyotaDecoder(db)
    counts: dict[int, int] = {}
    speeds = []
    for line in (drives[0] / "can.log").read_text().splitlines():
        _, _, frame = line.split()
        ident, data_hex = frame.split("#")
        can_id, data = int(ident, 16), bytes.fromhex(data_hex)
        counts[can_id] = counts.get(can_id, 0) + 1
        decoded = db.decode_message(can_id, data)
        if can_id == 0xB4:
            assert data[-1] == toyota_checksum(can_id, data)
            out = dec.decode(can_id, data, False)
            assert out.kind == "speed", out.detail
            speeds.append(decoded["SPEED"])
    dur = 25.0 / (20 * 0.44704)
    assert counts[0xB4] == pytest.approx(50 * dur, abs=2)
    assert counts[0xAA] == pytest.approx(80 * dur, abs=2)
    assert counts[0x24] == pytest.approx(80 * dur, abs=2)
    assert np.median(speeds) == pytest.approx(20 * 0.44704 * 3.6, abs=0.02)
    assert isinstance(db, cantools.database.Database)


def decoded_scans(path: Path, model: str = "VLP-32C") -> list[tuple[vd.TimePair, np.ndarray]]:
    return list(vd.read_pcap(str(path), reference_config(model, 0.0, 0.5, 120.0)))


def to_world(scen: Scenario, cfg: Config, pts: np.ndarray, t_s: np.ndarray) -> np.ndarray:
    """Decoded sensor points into the world frame with the simulator's true body pose."""
    surf = Surface(scen)
    traj = Trajectory(surf, scen.vehicle, scen.seed)
    ex = cfg.lidar["roof"].extrinsic
    r_ext = rpy_matrix(*(math.radians(a) for a in ex.rpy_deg))
    pose = traj.pose(t_s)
    rb = pose.rotation()
    body = pts @ r_ext.T + np.asarray(ex.xyz_m)
    return np.einsum("nij,nj->ni", rb, body) + np.stack([pose.x, pose.y, pose.z], axis=1)


def test_pcap_decodes_with_velodyne_decoder_and_returns_lie_on_the_surface(
    drives: tuple[Path, Path], cfg: Config
) -> None:
    scans = decoded_scans(drives[0] / "lidar.pcap")
    assert len(scans) >= 25
    udp = read_udp(drives[0] / "lidar.pcap")
    assert {len(p) for _, port, p in udp if port == 2368} == {1206}
    pos = [p for _, port, p in udp if port == 8308]
    assert len(pos) >= 2 and all(len(p) == 512 and p[202] == 2 and b"$GPRMC" in p for p in pos)
    scen = small()
    start = scen.start_ns / 1e9
    stamp, pts = scans[10]
    t = stamp.device + pts[:, 4] - start  # device time of each point after the drive start
    w = to_world(scen, cfg, pts[:, :3].astype(np.float64), t)
    surf = Surface(scen)
    res = w[:, 2] - surf.height(w[:, 0], w[:, 1])
    near = np.linalg.norm(pts[:, :3], axis=1) < 30
    # 2 cm range noise -> height noise 2 cm * sin(incidence) (< 2 cm); quantisation 4 mm
    assert np.median(np.abs(res[near])) < 0.012
    assert np.percentile(np.abs(res[near]), 99) < 0.07
    assert near.sum() > 10000


def test_pothole_returns_sit_at_its_depth_and_respect_occlusion(cfg: Config) -> None:
    scen = small()
    surf = Surface(scen)
    traj = Trajectory(surf, scen.vehicle, scen.seed)
    sim = LidarSim(surf, traj, cfg.lidar["roof"], 3, noise=False)
    f, hit = sim.firings(0, 1800 * 3)
    h = hit.reshape(-1, 3)
    h = h[np.isfinite(h[:, 0])]
    pot = surf.potholes[0]
    rho = pot.rho(h[:, 0], h[:, 1])
    inner = rho < 0.5
    assert inner.sum() > 50
    base = surf.road.base_height_st(*surf.road.st(h[inner, 0], h[inner, 1])) + surf.road.roughness(
        h[inner, 0], h[inner, 1]
    )
    drop = base - h[inner, 2]
    expect = pot.spec.depth_m * (1 - rho[inner] ** 6)
    assert np.abs(drop - expect).max() < 0.002
    assert np.median(drop) > 0.07
    assert (rho < 1).sum() > inner.sum()
    with_noise = LidarSim(surf, traj, cfg.lidar["roof"], 3, noise=True)
    fn, _ = with_noise.firings(0, 1800)
    diff = fn.range_m - f.range_m[:1800]
    both = (fn.range_m > 0) & (f.range_m[:1800] > 0)
    assert np.std(diff[both]) == pytest.approx(0.02, rel=0.1)
    assert 0.005 < (f.range_m[:1800] > 0).mean() - (fn.range_m > 0).mean() + 0.01 < 0.03


def test_no_ray_passes_below_the_surface_before_its_hit(cfg: Config) -> None:
    scen = small()
    surf = Surface(scen)
    traj = Trajectory(surf, scen.vehicle, scen.seed)
    sim = LidarSim(surf, traj, cfg.lidar["roof"], 3, noise=False)
    first = 1800 * 2
    _f, hit = sim.firings(first, 1800)
    pose = traj.pose((first + np.arange(1800)) * sim.model.sequence_us * 1e-6)
    rb = pose.rotation()
    origin = np.stack([pose.x, pose.y, pose.z], axis=1) + rb @ sim.t_ext
    o = np.broadcast_to(origin[:, None, :], hit.shape).reshape(-1, 3)
    h = hit.reshape(-1, 3)
    pot = surf.potholes[0]
    ok = np.isfinite(h[:, 0]) & (pot.rho(h[:, 0], h[:, 1]) < 1.3)
    o, h = o[ok], h[ok]
    assert len(h) > 30
    k = np.linspace(0.0, 0.995, 400)[None, :, None]
    p = o[:, None, :] + (h - o)[:, None, :] * k
    z_surf = surf.height(p[..., 0].ravel(), p[..., 1].ravel()).reshape(p.shape[:2])
    assert (p[..., 2] - z_surf).min() > -0.002


def test_body_pitch_shows_in_the_returns(cfg: Config) -> None:
    # braking from 30 mph to a stop on a flat road: the nose dips, and the ground seen through the fixed
    # extrinsic tilts by the body pitch
    base = small()
    scen = replace(
        base,
        road=replace(base.road, length_m=80.0),
        vehicle=replace(
            base.vehicle,
            speed_mph=None,
            segments=(_seg(until_m=60.0, mph=30.0), _seg(stop_s=1.0), _seg(until_m=80.0, mph=10.0)),
        ),
    )
    surf = Surface(scen)
    traj = Trajectory(surf, scen.vehicle, scen.seed)
    braking = np.flatnonzero(traj.accel < -1.8)
    t_mid = traj.t[braking[len(braking) // 2]]
    sim = LidarSim(surf, traj, cfg.lidar["roof"], 3, noise=False)
    first = int(t_mid / (sim.model.sequence_us * 1e-6)) // 12 * 12
    f, hit = sim.firings(first, 1800)
    pose = traj.pose((first + np.arange(1800)) * sim.model.sequence_us * 1e-6)
    fwd = np.abs((f.azimuth_deg + 180) % 360 - 180) < 25  # the firings that look ahead
    pitch = float(np.degrees(pose.pitch[fwd]).mean())
    assert pitch > 0.7
    # world hits into the body frame through the true pose (a driver knows only the extrinsic: this is its view)
    rb = pose.rotation()
    org = np.stack([pose.x, pose.y, pose.z], axis=1)
    body = np.einsum("fji,flj->fli", rb, hit - org[:, None, :])[fwd].reshape(-1, 3)
    body = body[np.isfinite(body[:, 0])]
    sel = (np.abs(body[:, 1]) < 1.5) & (body[:, 0] > 3) & (body[:, 0] < 12)
    a = np.linalg.lstsq(np.c_[body[sel, 0], body[sel, 1], np.ones(sel.sum())], body[sel, 2], rcond=None)[0]
    assert math.degrees(math.atan(a[0])) == pytest.approx(pitch, abs=0.05)


def _seg(**kw: float) -> object:
    from tools.sim.scenario import SpeedSegment

    return SpeedSegment(**kw)
