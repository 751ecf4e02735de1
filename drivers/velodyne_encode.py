"""Velodyne packet encoder: firings in, byte-exact UDP payloads out (VLP-16, VLP-32C, HDL-32E).

Used by the tests and by the simulator. The API::

    from drivers.velodyne_encode import Firings, encode_sweep, encode_position_packet

    f = Firings(
        azimuth_deg=az,          # (F,) azimuth of each firing sequence, degrees clockwise from the sensor's +x
        time_us=t,               # (F,) device time of each sequence, microseconds past the hour (wraps at 3.6e9)
        range_m=r,               # (F, L) per-laser range, metres (0 or out of 0..65535 units: "no return")
        intensity=i,             # (F, L) per-laser intensity 0..255
        range2_m=r2, intensity2=i2,  # dual return only: the LAST return (range_m/intensity are the strongest)
    )
    packets = encode_sweep("VLP-32C", "dual", f)     # list[bytes], each 1206 bytes
    pos = encode_position_packet(device_time_us, utc, lat_deg, lon_deg, pps_state="locked")  # 512 bytes

A firing sequence fires every laser once; L is the model's laser count in channel order (see
:mod:`drivers.velodyne_models`). Laser j of a sequence fires ``model.laser_offset_us()[j]`` after the sequence,
so a decoder places its point at azimuth ``azimuth_deg + rate * offset + azimuth_offset_deg[j]`` where rate is
the rotation rate it measures over the packet: give the ranges as seen along that direction, with the firings
at a steady rate inside a packet (a VLP-16 block carries two sequences but only the first one's azimuth; the
decoder interpolates the second). Packets hold ``model.firings_per_packet(mode)`` sequences (VLP-16: 24 single,
12 dual; 32-laser models: 12 single, 6 dual); F must be a multiple of it. The packet's timestamp is the time of
its first sequence; byte 1204 the return mode (0x37 strongest, 0x38 last, 0x39 dual), byte 1205 the product
ID (0x21 HDL-32E, 0x22 VLP-16, 0x28 VLP-32C). In dual return, even blocks hold the last return and odd blocks
the strongest (as the sensor does: if the strongest is also the last return, the sensor puts the second
strongest in the odd block; the caller chooses what range_m holds). Ranges are rounded to the model's unit
(2 mm; 4 mm on the VLP-32C), azimuths to 0.01 degree.

The position packet follows the VLP-16/VLP-32C layout: bytes 198-201 the device time (us past the hour),
byte 202 the PPS status (0 absent, 1 synchronising, 2 locked, 3 error), bytes 206-277 a $GPRMC sentence with a
valid checksum, zeros elsewhere.
"""

from __future__ import annotations

import datetime as dt
import struct
from dataclasses import dataclass

import numpy as np

from drivers.velodyne_models import (
    BLOCKS_PER_PACKET,
    CHANNELS_PER_BLOCK,
    POSITION_PACKET_BYTES,
    PRODUCT_BYTE,
    RETURN_MODE_BYTE,
    Model,
    ReturnMode,
    model,
)

_BLOCK_DTYPE = np.dtype([("flag", "<u2"), ("azimuth", "<u2"), ("ch", [("d", "<u2"), ("i", "u1")], (32,))])
_PACKET_DTYPE = np.dtype([("blocks", _BLOCK_DTYPE, (12,)), ("stamp", "<u4"), ("mode", "u1"), ("product", "u1")])
assert _PACKET_DTYPE.itemsize == 1206

HOUR_US = 3_600_000_000
PPS_CODE = {"absent": 0, "searching": 1, "locked": 2, "error": 3}


@dataclass
class Firings:
    """Firing sequences to encode (see the module docstring for units and shapes)."""

    azimuth_deg: np.ndarray
    time_us: np.ndarray
    range_m: np.ndarray
    intensity: np.ndarray
    range2_m: np.ndarray | None = None
    intensity2: np.ndarray | None = None

    def __len__(self) -> int:
        return int(np.asarray(self.azimuth_deg).shape[0])


def _units(m: Model, r: np.ndarray) -> np.ndarray:
    u = np.rint(np.asarray(r, dtype=np.float64) / m.distance_unit_m)
    return np.where((u > 0) & (u <= 65535), u, 0).astype(np.uint16)


def _check(m: Model, mode: ReturnMode, f: Firings) -> None:
    n = len(f)
    per = m.firings_per_packet(mode)
    for name in ("range_m", "intensity") + (("range2_m", "intensity2") if mode == "dual" else ()):
        arr = getattr(f, name)
        if arr is None:
            raise ValueError(f"{name} is required for {mode} return")
        if np.shape(arr) != (n, m.lasers):
            raise ValueError(f"{name} must have shape ({n}, {m.lasers}) for {m.name}, got {np.shape(arr)}")
    if np.shape(f.time_us) != (n,):
        raise ValueError(f"time_us must have shape ({n},), got {np.shape(f.time_us)}")
    if n % per:
        raise ValueError(f"{m.name} {mode}: {n} firings is not a multiple of {per} (firings per packet)")


def encode_sweep(model_name: str, return_mode: ReturnMode, firings: Firings) -> list[bytes]:
    """The data packets (1206 bytes each) carrying ``firings``, in order."""
    m = model(model_name)
    if return_mode not in RETURN_MODE_BYTE:
        raise ValueError(f"unknown return mode {return_mode!r} (strongest, last or dual)")
    _check(m, return_mode, firings)
    per = m.firings_per_packet(return_mode)
    n_packets = len(firings) // per
    spb = m.sequences_per_block
    blocks_per_ret = BLOCKS_PER_PACKET // (2 if return_mode == "dual" else 1)

    def block_channels(r: np.ndarray, i: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        # (F, L) -> (packets, blocks_per_ret, 32): spb consecutive sequences side by side in one block
        d = _units(m, r).reshape(n_packets, blocks_per_ret, spb * m.lasers)
        inten = np.clip(np.rint(np.asarray(i, dtype=np.float64)), 0, 255).astype(np.uint8)
        return d, inten.reshape(n_packets, blocks_per_ret, CHANNELS_PER_BLOCK)

    az = np.rint(np.mod(np.asarray(firings.azimuth_deg, dtype=np.float64), 360.0) * 100.0).astype(np.int64) % 36000
    block_az = az.reshape(n_packets, blocks_per_ret, spb)[:, :, 0].astype(np.uint16)
    pk = np.zeros(n_packets, dtype=_PACKET_DTYPE)
    pk["blocks"]["flag"] = 0xEEFF  # bytes ff ee
    d1, i1 = block_channels(firings.range_m, firings.intensity)
    if return_mode == "dual":
        assert firings.range2_m is not None and firings.intensity2 is not None
        d2, i2 = block_channels(firings.range2_m, firings.intensity2)
        pk["blocks"]["azimuth"][:, 0::2] = block_az
        pk["blocks"]["azimuth"][:, 1::2] = block_az
        pk["blocks"]["ch"]["d"][:, 0::2] = d2  # last return in even blocks
        pk["blocks"]["ch"]["i"][:, 0::2] = i2
        pk["blocks"]["ch"]["d"][:, 1::2] = d1  # strongest in odd blocks
        pk["blocks"]["ch"]["i"][:, 1::2] = i1
    else:
        pk["blocks"]["azimuth"] = block_az
        pk["blocks"]["ch"]["d"] = d1
        pk["blocks"]["ch"]["i"] = i1
    t = np.rint(np.asarray(firings.time_us, dtype=np.float64)).astype(np.int64) % HOUR_US
    pk["stamp"] = t.reshape(n_packets, per)[:, 0].astype(np.uint32)
    pk["mode"] = RETURN_MODE_BYTE[return_mode]
    pk["product"] = PRODUCT_BYTE[m.name]
    raw = pk.tobytes()
    size = _PACKET_DTYPE.itemsize
    return [raw[k * size : (k + 1) * size] for k in range(n_packets)]


def _nmea_checksum(body: str) -> str:
    c = 0
    for ch in body.encode("ascii"):
        c ^= ch
    return f"{c:02X}"


def gprmc(utc: dt.datetime, lat_deg: float, lon_deg: float, speed_kn: float = 0.0, course_deg: float = 0.0) -> str:
    """A valid $GPRMC sentence (with checksum, without CR LF) for ``utc`` at lat/lon."""
    utc = utc.astimezone(dt.UTC) if utc.tzinfo else utc.replace(tzinfo=dt.UTC)
    lat_a, lon_a = abs(lat_deg), abs(lon_deg)
    lat = f"{int(lat_a):02d}{(lat_a - int(lat_a)) * 60:07.4f},{'N' if lat_deg >= 0 else 'S'}"
    lon = f"{int(lon_a):03d}{(lon_a - int(lon_a)) * 60:07.4f},{'E' if lon_deg >= 0 else 'W'}"
    hms = utc.strftime("%H%M%S") + f".{utc.microsecond // 10000:02d}"
    body = f"GPRMC,{hms},A,{lat},{lon},{speed_kn:05.1f},{course_deg:05.1f},{utc.strftime('%d%m%y')},,,A"
    return f"${body}*{_nmea_checksum(body)}"


def encode_position_packet(
    device_time_us: int,
    utc: dt.datetime,
    lat_deg: float,
    lon_deg: float,
    pps_state: str = "locked",
    speed_kn: float = 0.0,
    course_deg: float = 0.0,
) -> bytes:
    """A 512-byte position packet: device time, PPS state (absent/searching/locked/error) and a $GPRMC."""
    if pps_state not in PPS_CODE:
        raise ValueError(f"unknown PPS state {pps_state!r} (one of {', '.join(PPS_CODE)})")
    buf = bytearray(POSITION_PACKET_BYTES)
    struct.pack_into("<IB", buf, 198, int(device_time_us) % HOUR_US, PPS_CODE[pps_state])
    sentence = (gprmc(utc, lat_deg, lon_deg, speed_kn, course_deg) + "\r\n").encode("ascii")
    if len(sentence) > 72:
        raise ValueError(f"NMEA sentence of {len(sentence)} bytes does not fit the 72-byte field")
    buf[206 : 206 + len(sentence)] = sentence
    return bytes(buf)
