"""Vehicle speed and yaw rate from CAN frames, decoded with cantools from a DBC.

Toyota (11-bit ids): SPEED 0xB4 with its checksum verified, WHEEL_SPEEDS 0xAA (the mean of the four
wheels), KINEMATICS 0x24 YAW_RATE when the DBC has it. J1939 (29-bit ids): CCVS1 WheelBasedVehicleSpeed
(SPN 84), matched by PGN 65265 whatever the priority, from the source address the config names; a raw value
>= 0xFB00 is J1939's error / not-available indicator. Every frame gives one :class:`Outcome`; the driver
counts the kinds (checksum, range, length: errors; unknown, other_source, not_available, ignored: not).
Speeds leave here in m/s, yaw rates in rad/s counter-clockwise positive.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Literal, cast

import cantools
from cantools.database.can import Database, Signal
from cantools.database.can import Message as DbcMessage

from edge.config.schema import CanConfig

KMH_PER_MPS = 3.6
OutcomeKind = Literal[
    "speed", "yaw", "unknown", "ignored", "checksum", "range", "length", "not_available", "other_source"
]
ERROR_KINDS = frozenset({"checksum", "range", "length"})
BUILTIN_DBCS = ("toyota", "j1939", "pothole_alert")

TOYOTA_SPEED = "SPEED"
TOYOTA_WHEELS = "WHEEL_SPEEDS"
TOYOTA_YAW = "KINEMATICS"
WHEEL_SIGNALS = ("WHEEL_SPEED_FL", "WHEEL_SPEED_FR", "WHEEL_SPEED_RL", "WHEEL_SPEED_RR")
CCVS1_PGN = 65265
CCVS1_SPEED = "WheelBasedVehicleSpeed"


class DbcError(ValueError):
    """A DBC that cannot be loaded or lacks a message the protocol needs (names the file and the message)."""


@dataclass(frozen=True)
class Outcome:
    """What one frame gave: a speed (m/s), a yaw rate (rad/s), or why it gave nothing."""

    kind: OutcomeKind
    speed_mps: float | None = None
    yaw_rate_rps: float | None = None
    signal: str = ""
    detail: str = ""


UNKNOWN = Outcome("unknown")
IGNORED = Outcome("ignored")


def dbc_path(spec: str) -> Path:
    """The file a config's ``dbc`` names: a path, or ``builtin:NAME`` for the DBCs shipped in edge/data/dbc."""
    if spec.startswith("builtin:"):
        name = spec.removeprefix("builtin:")
        if name not in BUILTIN_DBCS:
            raise DbcError(f"unknown builtin DBC {spec!r} (have: {', '.join('builtin:' + n for n in BUILTIN_DBCS)})")
        return Path(str(resources.files("edge") / "data" / "dbc" / f"{name}.dbc"))
    return Path(spec)


def load_dbc(spec: str) -> Database:
    """Load a DBC non-strictly (opendbc's Toyota files have overlapping signals cantools rejects when strict)."""
    path = dbc_path(spec)
    try:
        db = cantools.database.load_file(str(path), strict=False)
    except (OSError, cantools.database.UnsupportedDatabaseFormatError, ValueError) as exc:
        raise DbcError(f"cannot load DBC {path}: {exc}") from exc
    if not isinstance(db, Database):
        raise DbcError(f"{path} is not a CAN database")
    return db


def toyota_checksum(address: int, data: bytes | bytearray) -> int:
    """opendbc's toyota_checksum: len + the address bytes + every data byte but the last, & 0xFF."""
    s = len(data) + (address & 0xFF) + ((address >> 8) & 0xFF)
    return (s + sum(data[:-1])) & 0xFF


def j1939_pgn(can_id: int) -> int:
    """The PGN of a 29-bit J1939 id (PDU1: the destination byte is not part of it)."""
    pf = (can_id >> 16) & 0xFF
    return (can_id >> 8) & (0x3FFFF if pf >= 240 else 0x3FF00)


def j1939_not_available(raw: int, length: int) -> bool:
    """J1939 parameter ranges: the top 5/256 of a field (>= 0xFB.. ) mean error or not available."""
    return length >= 8 and raw >= 0xFB << (length - 8)


def _in_range(sig: Signal, value: float) -> bool:
    """Inside the DBC's [min|max], give or take half a step (DBC limits are rounded: 250.996 for 0xFAFF/256)."""
    lo, hi = sig.minimum, sig.maximum
    slack = abs(float(sig.scale)) / 2
    return (lo is None or value >= lo - slack) and (hi is None or value <= hi + slack)


def _signals(msg: DbcMessage, data: bytes | bytearray, scaling: bool = True) -> Mapping[str, float]:
    """cantools' decode of a plain (not multiplexed) message, choices not applied."""
    return cast("Mapping[str, float]", msg.decode(bytes(data), decode_choices=False, scaling=scaling))


def _message(db: Database, name: str, path: str) -> DbcMessage:
    try:
        return db.get_message_by_name(name)
    except KeyError:
        raise DbcError(f"DBC {path} has no message {name}") from None


class ToyotaDecoder:
    """SPEED (checksum verified) or WHEEL_SPEEDS (mean) for the speed, KINEMATICS for the yaw rate."""

    def __init__(self, db: Database, source: Literal["SPEED", "WHEEL_SPEEDS"] = "SPEED", path: str = "") -> None:
        self.speed = _message(db, TOYOTA_SPEED, path)
        self.wheels = _message(db, TOYOTA_WHEELS, path)
        self.source = source
        self.yaw: DbcMessage | None = None
        try:
            self.yaw = db.get_message_by_name(TOYOTA_YAW)
            self.yaw.get_signal_by_name("YAW_RATE")
        except KeyError:
            self.yaw = None
        self._speed_sig = self.speed.get_signal_by_name("SPEED")
        self._has_checksum = any(s.name == "CHECKSUM" for s in self.speed.signals)
        self._wheel_sigs = [self.wheels.get_signal_by_name(n) for n in WHEEL_SIGNALS]
        self._ids: dict[int, str] = {self.speed.frame_id: TOYOTA_SPEED, self.wheels.frame_id: TOYOTA_WHEELS}
        if self.yaw is not None:
            self._ids[self.yaw.frame_id] = TOYOTA_YAW

    def decode(self, can_id: int, data: bytes | bytearray, extended: bool) -> Outcome:
        which = None if extended else self._ids.get(can_id)
        if which is None:
            return UNKNOWN
        if which == TOYOTA_YAW:
            return self._decode_yaw(data)
        if which != self.source:
            return IGNORED
        if which == TOYOTA_SPEED:
            return self._decode_speed(data)
        return self._decode_wheels(data)

    def _decode_speed(self, data: bytes | bytearray) -> Outcome:
        msg = self.speed
        if len(data) != msg.length:
            return Outcome("length", detail=f"{msg.name} 0x{msg.frame_id:X}: {len(data)} bytes, DBC says {msg.length}")
        if self._has_checksum:
            expect = toyota_checksum(msg.frame_id, data)
            if data[-1] != expect:
                return Outcome(
                    "checksum", detail=f"{msg.name} 0x{msg.frame_id:X}: checksum 0x{data[-1]:02X} != 0x{expect:02X}"
                )
        kmh = float(_signals(msg, data)["SPEED"])
        if not _in_range(self._speed_sig, kmh):
            return Outcome("range", detail=f"{msg.name}.SPEED {kmh} km/h outside the DBC range")
        return Outcome("speed", speed_mps=kmh / KMH_PER_MPS, signal=f"{msg.name}.SPEED")

    def _decode_wheels(self, data: bytes | bytearray) -> Outcome:
        msg = self.wheels
        if len(data) != msg.length:
            return Outcome("length", detail=f"{msg.name} 0x{msg.frame_id:X}: {len(data)} bytes, DBC says {msg.length}")
        values = _signals(msg, data)
        total = 0.0
        for sig in self._wheel_sigs:
            v = float(values[sig.name])
            if not _in_range(sig, v):
                return Outcome("range", detail=f"{msg.name}.{sig.name} {v} km/h outside the DBC range")
            total += v
        return Outcome("speed", speed_mps=total / len(self._wheel_sigs) / KMH_PER_MPS, signal=f"{msg.name}.mean")

    def _decode_yaw(self, data: bytes | bytearray) -> Outcome:
        msg = self.yaw
        assert msg is not None
        if len(data) != msg.length:
            return Outcome("length", detail=f"{msg.name} 0x{msg.frame_id:X}: {len(data)} bytes, DBC says {msg.length}")
        deg_s = float(_signals(msg, data)["YAW_RATE"])
        return Outcome("yaw", yaw_rate_rps=math.radians(deg_s), signal=f"{msg.name}.YAW_RATE")


class J1939Decoder:
    """CCVS1 wheel-based speed by PGN (any priority) from one source address."""

    def __init__(self, db: Database, source_address: int, path: str = "") -> None:
        by_pgn = {j1939_pgn(m.frame_id): m for m in db.messages if m.is_extended_frame}
        if CCVS1_PGN not in by_pgn:
            raise DbcError(f"DBC {path} has no message with PGN {CCVS1_PGN} (CCVS1)")
        self.ccvs1 = by_pgn[CCVS1_PGN]
        try:
            self._sig = self.ccvs1.get_signal_by_name(CCVS1_SPEED)
        except KeyError:
            raise DbcError(f"DBC {path}: {self.ccvs1.name} has no signal {CCVS1_SPEED}") from None
        self.source_address = source_address

    def decode(self, can_id: int, data: bytes | bytearray, extended: bool) -> Outcome:
        if not extended or j1939_pgn(can_id) != CCVS1_PGN:
            return UNKNOWN
        if can_id & 0xFF != self.source_address:
            return Outcome("other_source", detail=f"CCVS1 from source address 0x{can_id & 0xFF:02X}")
        msg, sig = self.ccvs1, self._sig
        if len(data) != msg.length:
            return Outcome("length", detail=f"{msg.name} 0x{can_id:08X}: {len(data)} bytes, DBC says {msg.length}")
        raw = int(_signals(msg, data, scaling=False)[sig.name])
        if j1939_not_available(raw, sig.length):
            return Outcome("not_available", detail=f"{msg.name}.{sig.name} raw 0x{raw:X}")
        kmh = float(cast("float", sig.conversion.raw_to_scaled(raw, decode_choices=False)))
        if not _in_range(sig, kmh):
            return Outcome("range", detail=f"{msg.name}.{sig.name} {kmh} km/h outside the DBC range")
        return Outcome("speed", speed_mps=kmh / KMH_PER_MPS, signal=f"{msg.name}.{sig.name}")


Decoder = ToyotaDecoder | J1939Decoder


def make_decoder(cfg: CanConfig) -> Decoder:
    """The decoder a CAN config asks for (DbcError when its DBC cannot serve the protocol)."""
    db = load_dbc(cfg.dbc)
    path = str(dbc_path(cfg.dbc))
    if cfg.protocol == "toyota":
        return ToyotaDecoder(db, cfg.toyota_speed, path)
    if cfg.j1939_source_address is None:
        raise DbcError("j1939 needs j1939_source_address")
    return J1939Decoder(db, cfg.j1939_source_address, path)
