"""Velodyne packet checks, gap counting, device-time stamps and scan assembly (a thin layer on velodyne-decoder).

velodyne-decoder's StreamDecoder (C++) turns packets into one point cloud per rotation, cut at the configured
angle; this module adds what a vehicle driver needs around it: malformed packets are found and skipped before
they reach it, the model comes from the config (a packet whose product byte disagrees is decoded as the
configured model, and reported), gaps are counted by device time and azimuth, the return type is mapped to
LidarScan's convention and the scan is stamped from device time (PPS) or host receipt.
"""

from __future__ import annotations

import datetime as dt
import struct
from dataclasses import dataclass

import numpy as np
import velodyne_decoder as vd

from drivers.velodyne_models import (
    BLOCK_FLAG,
    DATA_PACKET_BYTES,
    MODEL_OF_PRODUCT_BYTE,
    POSITION_PACKET_BYTES,
    PRODUCT_BYTE,
    RETURN_MODE_OF_BYTE,
    Model,
    ModelName,
    ReturnMode,
    model,
)

HOUR_US = 3_600_000_000
HOUR_NS = 3_600_000_000_000
_VD_MODEL: dict[ModelName, vd.Model] = {
    "VLP-16": vd.Model.VLP16,
    "VLP-32C": vd.Model.VLP32C,
    "HDL-32E": vd.Model.HDL32E,
}
_FLAGS = BLOCK_FLAG[:1] * 12, BLOCK_FLAG[1:] * 12
_TAIL = struct.Struct("<IBB")  # device time (us past the hour), return mode, product
_AZ = struct.Struct("<H")
PPS_STATES = ("absent", "searching", "locked", "error")


def packet_fault(data: bytes) -> str | None:
    """Why ``data`` is not a data packet ("size" or "flags"), or None when it is well formed."""
    if len(data) != DATA_PACKET_BYTES:
        return "size"
    if data[0:1200:100] != _FLAGS[0] or data[1:1200:100] != _FLAGS[1]:
        return "flags"
    return None


@dataclass(frozen=True)
class PacketTail:
    """The fields of a data packet the driver looks at besides the points."""

    toh_us: int
    return_mode: ReturnMode | None  # None: a byte this driver does not know (old HDL-32E firmware writes 0)
    product: int
    azimuth_first: int  # 0.01 degree
    azimuth_last: int

    @classmethod
    def parse(cls, data: bytes) -> PacketTail:
        toh, mode, product = _TAIL.unpack_from(data, 1200)
        return cls(
            toh, RETURN_MODE_OF_BYTE.get(mode), product, _AZ.unpack_from(data, 2)[0], _AZ.unpack_from(data, 1102)[0]
        )


class GapCounter:
    """Counts packets missing from the stream, judged by device time (primary) and azimuth.

    A packet more than 1.5 periods after the previous one (device time) or more than 1.5 packet spans away
    in azimuth is a gap; ``missing`` estimates the packets lost in it.
    """

    def __init__(self, m: Model) -> None:
        self.model = m
        self.gaps = 0
        self.missing = 0
        self._prev: PacketTail | None = None

    def observe(self, tail: PacketTail) -> bool:
        prev, self._prev = self._prev, tail
        if prev is None:
            return False
        mode = tail.return_mode or "strongest"
        period = self.model.packet_period_us(mode)
        dt_us = (tail.toh_us - prev.toh_us) % HOUR_US
        span = (tail.azimuth_last - tail.azimuth_first) % 36000  # over blocks-1 (single) or pairs-1 (dual)
        steps = 5 if mode == "dual" else 11
        daz = (tail.azimuth_first - prev.azimuth_first) % 36000
        by_time = 1.5 * period < dt_us < HOUR_US / 2
        by_azimuth = span > 0 and daz > 1.5 * span * (steps + 1) / steps and daz < 18000
        if by_time or by_azimuth:
            self.gaps += 1
            self.missing += max(1, round(dt_us / period) - 1) if by_time else 1
            return True
        return False


def resolve_hour_ns(toh_us: int, reference_ns: int) -> int:
    """UTC ns of a device time ``toh_us`` (us past the hour), taking the hour that puts it nearest ``reference_ns``."""
    base = reference_ns - reference_ns % HOUR_NS
    best = base + toh_us * 1000
    for cand in (best - HOUR_NS, best + HOUR_NS):
        if abs(cand - reference_ns) < abs(best - reference_ns):
            best = cand
    return best


@dataclass(frozen=True)
class Position:
    """What a position packet says: device time, PPS state and the NMEA sentence (UTC from its $GPRMC)."""

    toh_us: int
    pps: str
    nmea: str
    utc_ns: int | None


def _rmc_utc_ns(nmea: str) -> int | None:
    f = nmea.split("*")[0].split(",")
    if len(f) < 10 or not f[0].endswith("RMC") or len(f[1]) < 6 or len(f[9]) != 6:
        return None
    try:
        hh, mm, ss = int(f[1][0:2]), int(f[1][2:4]), float(f[1][4:])
        day, mon, yy = int(f[9][0:2]), int(f[9][2:4]), int(f[9][4:6])
        t = dt.datetime(2000 + yy if yy < 80 else 1900 + yy, mon, day, hh, mm, tzinfo=dt.UTC)
    except ValueError:
        return None
    return int(t.timestamp()) * 1_000_000_000 + round(ss * 1e9)


def parse_position(data: bytes) -> Position:
    """Decode a 512-byte position packet (ValueError naming the problem when it is not one)."""
    if len(data) != POSITION_PACKET_BYTES:
        raise ValueError(f"position packet of {len(data)} bytes (expected {POSITION_PACKET_BYTES})")
    toh, pps = struct.unpack_from("<IB", data, 198)
    raw = data[206:278].split(b"\x00", 1)[0]
    nmea = raw.decode("ascii", errors="replace").strip()
    return Position(toh, PPS_STATES[pps] if pps < 4 else "error", nmea, _rmc_utc_ns(nmea) if nmea else None)


@dataclass
class DecodedScan:
    """One rotation: point arrays in LidarScan's convention, plus the stamps of its first packet."""

    host_s: float  # host wall time at receipt of the scan's first packet
    device_s: float  # velodyne-decoder's device time of the first packet (its hour from host_s)
    xyz: np.ndarray  # (N, 3) float32
    t_offset_s: np.ndarray  # (N,) float32, after the first packet's device time
    ring: np.ndarray
    intensity: np.ndarray
    return_type: np.ndarray  # 0 strongest/single, 1 last, 2 second strongest

    @property
    def device_toh_us(self) -> int:
        return round((self.device_s % 3600.0) * 1e6)


def map_return_type(points: np.ndarray) -> np.ndarray:
    """LidarScan's return type from velodyne-decoder's (1 strongest, 2 last, 3 both).

    A strongest-block point weaker than the last return at the same column and ring is the second strongest
    (the sensor reports that when the strongest return is also the last).
    """
    rt = points[:, 7].astype(np.int64)
    out = np.where(rt == 2, 1, 0).astype(np.uint8)
    strongest, last = np.flatnonzero(rt == 1), np.flatnonzero(rt == 2)
    if strongest.size and last.size:
        key = points[:, 5].astype(np.int64) * 256 + points[:, 6].astype(np.int64)
        order = np.argsort(key[last], kind="stable")
        sorted_keys = key[last][order]
        pos = np.searchsorted(sorted_keys, key[strongest])
        pos_c = np.minimum(pos, sorted_keys.size - 1)
        paired = sorted_keys[pos_c] == key[strongest]
        partner = last[order[pos_c]]
        weaker = paired & (points[strongest, 3] < points[partner, 3])
        out[strongest[weaker]] = 2
    return out


def to_scan(stamp: vd.TimePair, points: np.ndarray) -> DecodedScan:
    return DecodedScan(
        host_s=float(stamp.host),
        device_s=float(stamp.device),
        xyz=np.ascontiguousarray(points[:, 0:3], dtype=np.float32),
        t_offset_s=np.ascontiguousarray(points[:, 4], dtype=np.float32),
        ring=points[:, 6].astype(np.uint8),
        intensity=points[:, 3].astype(np.uint8),
        return_type=map_return_type(points),
    )


def reference_config(model_name: str, cut_angle_deg: float, min_range_m: float, max_range_m: float) -> vd.Config:
    """The velodyne-decoder config this driver decodes with (tests decode files with the same one)."""
    return vd.Config(
        model=_VD_MODEL[model(model_name).name],
        cut_angle=cut_angle_deg,
        min_range=min_range_m,
        max_range=max_range_m,
        timestamp_first_packet=True,
    )


class ScanAssembler:
    """Packets of the configured model in, one :class:`DecodedScan` per rotation out.

    Packets must already have passed :func:`packet_fault`. A packet whose product byte names another model
    is decoded as the configured one (its product byte replaced before decoding); ``mismatched`` counts them.
    """

    def __init__(self, model_name: str, cut_angle_deg: float, min_range_m: float, max_range_m: float) -> None:
        self.model = model(model_name)
        self._args = (model_name, cut_angle_deg, min_range_m, max_range_m)
        self._product = PRODUCT_BYTE[self.model.name]
        self._decoder = vd.StreamDecoder(reference_config(*self._args))
        self.pending = 0  # packets fed since the last scan came out
        self.mismatched = 0
        self.last_mismatch: ModelName | int | None = None

    def feed(self, host_s: float, data: bytes, product: int) -> DecodedScan | None:
        if product != self._product:
            self.mismatched += 1
            self.last_mismatch = MODEL_OF_PRODUCT_BYTE.get(product, product)
            patched = bytearray(data)
            patched[1205] = self._product
            data = bytes(patched)
        self.pending += 1
        result = self._decoder.decode(host_s, data)
        if result is None:
            return None
        self.pending = 1 if self.pending > 1 else 0  # the packet that completed it starts the next scan
        return to_scan(result[0], result[1])

    def flush(self) -> DecodedScan | None:
        """The partial scan held now (the stream stopped), or None; the next packet starts afresh."""
        if self.pending == 0:
            return None
        result = self._decoder.finish()
        self._decoder = vd.StreamDecoder(reference_config(*self._args))
        self.pending = 0
        if result is None or len(result[1]) == 0:
            return None
        return to_scan(result[0], result[1])
