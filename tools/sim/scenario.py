"""Scenarios: a road, its potholes and distractors, and how the vehicle drives it (TOML or random).

A scenario file (see tools/sim/scenarios/default.toml and docs/sim.md)::

    [scenario]  name, origin_lat_deg, origin_lon_deg, heading_deg (compass), start_utc, seed
    [road]      length_m, lanes, lane_width_m, cross_slope, grade, roughness_m,
                curves = [{start_m, length_m, curvature_per_m}]
    [vehicle]   speed_mph or segments = [{until_m, mph} | {stop_s}], lane, wander_m, duration_s (speed 0 only)
    [[potholes]]    s_m, t_m, length_m, width_m, depth_m, yaw_deg, irregularity, water_fill, id
    [[distractors]] kind, s_m, t_m, length_m, width_m, height_m, yaw_deg

s is the distance along the route from its start, t the offset from the centre line (left positive); the
vehicle drives lane 0, the right-hand lane (t = -lane_width/2). Unknown keys are an error naming the key.
"""

from __future__ import annotations

import datetime as dt
import math
import tomllib
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

MPH = 0.44704  # metres per second in one mile per hour
DISTRACTOR_KINDS = ("manhole", "patch", "speed_hump", "drain", "joint", "crack", "rut", "shadow")


class ScenarioError(ValueError):
    """A scenario that cannot be used; the message names the file and the key."""


@dataclass(frozen=True)
class Curve:
    start_m: float
    length_m: float
    curvature_per_m: float  # 1/radius, left positive


@dataclass(frozen=True)
class RoadSpec:
    length_m: float = 300.0
    lanes: int = 2
    lane_width_m: float = 3.6
    cross_slope: float = 0.02
    grade: float = 0.01
    roughness_m: float = 0.0015
    curves: tuple[Curve, ...] = ()


@dataclass(frozen=True)
class SpeedSegment:
    """Drive at mph until the vehicle is at until_m, or (stop_s > 0) stop there for stop_s seconds."""

    until_m: float = math.inf
    mph: float = 0.0
    stop_s: float = 0.0


@dataclass(frozen=True)
class VehicleSpec:
    speed_mph: float | None = 30.0
    segments: tuple[SpeedSegment, ...] = ()
    lane: int = 0
    wander_m: float = 0.2
    duration_s: float = 10.0  # used when the vehicle never moves
    max_accel_mps2: float = 2.0


@dataclass(frozen=True)
class PotholeSpec:
    s_m: float
    t_m: float
    length_m: float
    width_m: float
    depth_m: float
    yaw_deg: float = 0.0
    irregularity: float = 0.15
    water_fill: float = 0.0  # fraction of the depth filled with water (0: dry)
    id: str = ""
    harmonics_seed: int = 0


@dataclass(frozen=True)
class DistractorSpec:
    kind: str
    s_m: float
    t_m: float
    length_m: float = 0.6
    width_m: float = 0.6
    height_m: float = 0.0  # signed: negative is recessed
    yaw_deg: float = 0.0
    id: str = ""


@dataclass(frozen=True)
class Scenario:
    name: str = "scenario"
    origin_lat_deg: float = 39.1361
    origin_lon_deg: float = -84.5186
    heading_deg: float = 0.0  # compass heading of the route's start (0 north, 90 east)
    start_utc: str = "2024-05-14T15:00:00Z"
    seed: int = 0
    road: RoadSpec = field(default_factory=RoadSpec)
    vehicle: VehicleSpec = field(default_factory=VehicleSpec)
    potholes: tuple[PotholeSpec, ...] = ()
    distractors: tuple[DistractorSpec, ...] = ()

    @property
    def start(self) -> dt.datetime:
        return dt.datetime.fromisoformat(self.start_utc.replace("Z", "+00:00")).astimezone(dt.UTC)

    @property
    def start_ns(self) -> int:
        return int(self.start.timestamp()) * 1_000_000_000 + self.start.microsecond * 1000


T = TypeVar("T")


def _build(cls: type[T], raw: Any, where: str) -> T:
    if not isinstance(raw, dict):
        raise ScenarioError(f"{where}: expected a table, got {type(raw).__name__}")
    known = {f.name: f for f in fields(cls)}  # type: ignore[arg-type]
    kwargs: dict[str, Any] = {}
    for key, value in raw.items():
        if key not in known:
            raise ScenarioError(f"{where}.{key}: unknown key (known: {', '.join(known)})")
        if key == "curves":
            value = tuple(_build(Curve, c, f"{where}.curves[{i}]") for i, c in enumerate(value))
        elif key == "segments":
            value = tuple(_build(SpeedSegment, c, f"{where}.segments[{i}]") for i, c in enumerate(value))
        elif isinstance(value, int) and not isinstance(value, bool) and known[key].type in ("float", "float | None"):
            value = float(value)
        kwargs[key] = value
    try:
        return cls(**kwargs)
    except TypeError as e:
        raise ScenarioError(f"{where}: {e}") from None


def from_dict(raw: dict[str, Any], where: str = "scenario") -> Scenario:
    top = dict(raw.get("scenario", {}))
    for key in raw:
        if key not in ("scenario", "road", "vehicle", "potholes", "distractors"):
            raise ScenarioError(f"{where}: unknown table [{key}]")
    sc = _build(Scenario, top, f"{where}: [scenario]")
    road = _build(RoadSpec, raw.get("road", {}), f"{where}: [road]")
    veh = _build(VehicleSpec, raw.get("vehicle", {}), f"{where}: [vehicle]")
    pots = tuple(_build(PotholeSpec, p, f"{where}: potholes[{i}]") for i, p in enumerate(raw.get("potholes", [])))
    dis = tuple(
        _build(DistractorSpec, d, f"{where}: distractors[{i}]") for i, d in enumerate(raw.get("distractors", []))
    )
    sc = replace(sc, road=road, vehicle=veh, potholes=_ids(pots, "p"), distractors=_ids(dis, "d"))
    validate(sc, where)
    return sc


def _ids(items: tuple[Any, ...], prefix: str) -> tuple[Any, ...]:
    return tuple(it if it.id else replace(it, id=f"{prefix}{i + 1:03d}") for i, it in enumerate(items))


def validate(sc: Scenario, where: str = "scenario") -> None:
    """Range checks; raises ScenarioError naming the item."""
    if sc.road.length_m <= 10:
        raise ScenarioError(f"{where}: road.length_m must be > 10 m")
    half = sc.road.lanes * sc.road.lane_width_m / 2
    for p in sc.potholes:
        if not (0.1 <= p.width_m <= p.length_m <= 3.0):
            raise ScenarioError(f"{where}: pothole {p.id}: need 0.1 <= width_m <= length_m <= 3.0")
        if not (0.0 < p.depth_m <= 0.3):
            raise ScenarioError(f"{where}: pothole {p.id}: depth_m must be in (0, 0.3]")
        if not (0 <= p.s_m <= sc.road.length_m) or abs(p.t_m) > half + 1.0:
            raise ScenarioError(f"{where}: pothole {p.id}: s_m/t_m off the road")
        if not (0.0 <= p.water_fill < 1.0) or not (0.0 <= p.irregularity <= 0.4):
            raise ScenarioError(f"{where}: pothole {p.id}: water_fill in [0, 1), irregularity in [0, 0.4]")
    for d in sc.distractors:
        if d.kind not in DISTRACTOR_KINDS:
            raise ScenarioError(f"{where}: distractor {d.id}: unknown kind {d.kind!r} (one of {DISTRACTOR_KINDS})")
    v = sc.vehicle
    if v.speed_mph is not None and not (0.0 <= v.speed_mph <= 70.0):
        raise ScenarioError(f"{where}: vehicle.speed_mph must be 0..70")
    for i, seg in enumerate(v.segments):
        if not (0.0 <= seg.mph <= 70.0) or seg.stop_s < 0:
            raise ScenarioError(f"{where}: vehicle.segments[{i}]: mph 0..70, stop_s >= 0")
    try:
        sc.start  # noqa: B018 - parses the time
    except ValueError as e:
        raise ScenarioError(f"{where}: scenario.start_utc: {e}") from None


def load(path: str | Path) -> Scenario:
    p = Path(path)
    try:
        raw = tomllib.loads(p.read_text(encoding="utf-8"))
    except (OSError, tomllib.TOMLDecodeError) as e:
        raise ScenarioError(f"{p}: {e}") from None
    return from_dict(raw, str(p))


def random_scenario(n_potholes: int, seed: int, speed_mph: float, length_m: float | None = None) -> Scenario:
    """N potholes (wheel paths, lane edges, some clustered, some water-filled) plus distractors."""
    rng = np.random.default_rng([seed, 0x5EED])
    lane_w = 3.6
    length = max(40.0, float(length_m)) if length_m else max(150.0, 40.0 + 20.0 * n_potholes)
    lane_c = -lane_w / 2
    wheel_paths = (lane_c - 0.8, lane_c + 0.8)
    edges = (-lane_w, 0.0)  # the lane's right edge and the centre line
    pots: list[PotholeSpec] = []
    first = min(30.0, 0.3 * length)
    s = first
    usable = length - min(25.0, 0.2 * length)
    spacing = (usable - s) / max(n_potholes, 1)
    while len(pots) < n_potholes:
        cluster = 1 if rng.random() > 0.25 else int(rng.integers(2, 4))
        t0 = float(rng.choice(wheel_paths)) if rng.random() < 0.7 else float(rng.choice(edges))
        for _ in range(min(cluster, n_potholes - len(pots))):
            length_p = float(rng.uniform(0.15, 1.5))
            width_p = float(np.clip(length_p * rng.uniform(0.5, 1.0), 0.15, length_p))
            pots.append(
                PotholeSpec(
                    s_m=round(s, 3),
                    t_m=round(t0 + float(rng.uniform(-0.3, 0.3)), 3),
                    length_m=round(length_p, 3),
                    width_m=round(width_p, 3),
                    depth_m=round(float(rng.uniform(0.010, 0.120)), 4),
                    yaw_deg=round(float(rng.uniform(-90, 90)), 1),
                    irregularity=round(float(rng.uniform(0.05, 0.25)), 3),
                    water_fill=round(float(rng.uniform(0.3, 0.7)), 2) if rng.random() < 0.15 else 0.0,
                    id=f"p{len(pots) + 1:03d}",
                    harmonics_seed=int(rng.integers(0, 2**31)),
                )
            )
            s += length_p + float(rng.uniform(0.5, 2.0))  # clusters: 0.5-2 m apart, edge to edge
        s = max(s, first + spacing * len(pots)) + 1.0
    kinds = ("manhole", "patch", "drain", "joint", "crack", "rut", "shadow", "speed_hump")
    dis: list[DistractorSpec] = []
    n_dis = max(3, n_potholes // 3)
    for i in range(n_dis):
        kind = kinds[i % len(kinds)]
        ds = float(rng.uniform(0.15 * length, 0.85 * length))
        dis.append(_distractor(kind, ds, lane_c, lane_w, rng, f"d{i + 1:03d}"))
    sc = Scenario(
        name=f"random-{n_potholes}-seed{seed}-{speed_mph:g}mph",
        seed=seed,
        road=RoadSpec(length_m=length, curves=(Curve(length * 0.4, length * 0.2, 0.004 * rng.choice([-1, 1])),)),
        vehicle=VehicleSpec(speed_mph=float(speed_mph)),
        potholes=tuple(pots),
        distractors=tuple(dis),
    )
    validate(sc, sc.name)
    return sc


def _distractor(
    kind: str, s: float, lane_c: float, lane_w: float, rng: np.random.Generator, id_: str
) -> DistractorSpec:
    wheel = lane_c + float(rng.choice([-0.8, 0.8]))
    if kind == "manhole":
        return DistractorSpec(kind, s, wheel, 0.6, 0.6, -0.008, 0.0, id_)
    if kind == "patch":
        return DistractorSpec(kind, s, wheel, float(rng.uniform(0.8, 2.5)), float(rng.uniform(0.6, 1.5)), 0.004, 0, id_)
    if kind == "drain":
        return DistractorSpec(kind, s, -lane_w + 0.25, 0.9, 0.4, -0.02, 0.0, id_)
    if kind == "joint":
        return DistractorSpec(kind, s, lane_c, 0.012, lane_w * 2, -0.006, 0.0, id_)
    if kind == "crack":
        return DistractorSpec(kind, s, wheel, float(rng.uniform(2, 6)), 0.006, -0.008, float(rng.uniform(-10, 10)), id_)
    if kind == "rut":
        return DistractorSpec(kind, s, wheel, float(rng.uniform(8, 20)), 0.6, -0.012, 0.0, id_)
    if kind == "shadow":
        return DistractorSpec(kind, s, lane_c, float(rng.uniform(2, 5)), float(rng.uniform(1.5, 3.0)), 0.0, 0.0, id_)
    return DistractorSpec("speed_hump", s, 0.0, 3.7, lane_w * 2, 0.075, 0.0, id_)
