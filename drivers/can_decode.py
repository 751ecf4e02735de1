"""Vehicle speed and yaw rate from CAN frames, decoded with the signal definitions of a DBC (cantools).

Toyota (11-bit ids): SPEED 0xB4 with its checksum verified, WHEEL_SPEEDS 0xAA (the mean of the four
wheels), KINEMATICS 0x24 YAW_RATE when the DBC has it. J1939 (29-bit ids): CCVS1 WheelBasedVehicleSpeed
(SPN 84), matched by PGN 65265 whatever the priority, from the source address the config names; a raw value
>= 0xFB00 is J1939's error / not-available indicator. Every frame gives one :class:`Outcome`; the driver
counts the kinds (checksum, range, length: errors; unknown, other_source, not_available, ignored: not).
Speeds leave here in m/s, yaw rates in rad/s counter-clockwise positive.

Only the configured messages are decoded, and of them only the signals used: cantools parses the DBC and a
:class:`SignalReader` reads one signal's bits straight from the payload (what cantools' ``decode`` gives for
that signal, without decoding the others; ``tests/test_can_decode.py`` checks them against cantools).
``route(can_id, extended)`` gives the handler of a frame id once (the driver keeps it by id), and
``can_filters()`` the python-can filters that let only the configured messages through.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from importlib import resources
from pathlib import Path
from typing import Literal, NamedTuple

import cantools
from can.typechecking import CanFilter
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
STANDARD_MASK = 0x7FF
PGN_MASK = 0x3FFFF << 8  # the bits of a 29-bit id that hold a PDU2 PGN (CCVS1 0xFEF1 is PDU2)


class DbcError(ValueError):
    """A DBC that cannot be loaded or lacks a message the protocol needs (names the file and the message)."""


class Outcome(NamedTuple):
    """What one frame gave: a speed (m/s), a yaw rate (rad/s), or why it gave nothing."""

    kind: OutcomeKind
    speed_mps: float | None = None
    yaw_rate_rps: float | None = None
    signal: str = ""
    detail: str = ""


UNKNOWN = Outcome("unknown")
IGNORED = Outcome("ignored")

Payload = bytes | bytearray
Handler = Callable[[Payload], Outcome]  # the decoding of one frame id's payloads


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


class SignalReader:
    """One plain integer signal of a DBC message, read from a payload of the message's length.

    The raw value is the signal's bits of the payload taken as one integer (big-endian for Motorola signals,
    whose DBC start bit is the most significant bit in sawtooth numbering; little-endian for Intel ones, whose
    start bit is the least significant), two's complement when signed; the scaled value is cantools'
    ``raw * scale + offset``. ``lo``/``hi`` are the DBC's [min|max] widened by half a step (DBC limits are
    rounded: 250.996 for 0xFAFF/256), infinite when the DBC gives none.
    """

    __slots__ = ("big_endian", "bits", "hi", "length", "lo", "mask", "name", "offset", "scale", "shift", "sign_bit")

    def __init__(self, msg: DbcMessage, sig: Signal, path: str = "") -> None:
        where = f"DBC {path}: {msg.name}.{sig.name}"
        if sig.is_float or sig.multiplexer_ids or sig.is_multiplexer:
            raise DbcError(f"{where}: float and multiplexed signals are not supported")
        bits = 8 * msg.length
        self.name = sig.name
        self.bits = sig.length
        self.length = msg.length
        self.big_endian = sig.byte_order == "big_endian"
        if self.big_endian:
            msb = (sig.start // 8) * 8 + (7 - sig.start % 8)  # the MSB's position counted from the first bit sent
            self.shift = bits - msb - sig.length
        else:
            self.shift = sig.start
        if self.shift < 0 or self.shift + sig.length > bits:
            raise DbcError(f"{where}: bits outside the message's {msg.length} bytes")
        self.mask = (1 << sig.length) - 1
        self.sign_bit = 1 << (sig.length - 1) if sig.is_signed else 0
        conv = sig.conversion
        self.scale: float = conv.scale
        self.offset: float = conv.offset
        slack = abs(float(sig.scale)) / 2
        self.lo = -math.inf if sig.minimum is None else sig.minimum - slack
        self.hi = math.inf if sig.maximum is None else sig.maximum + slack

    def raw(self, data: Payload) -> int:
        """The raw value (``data`` has the message's length)."""
        value = (int.from_bytes(data, "big" if self.big_endian else "little") >> self.shift) & self.mask
        if self.sign_bit and value & self.sign_bit:
            value -= self.sign_bit << 1
        return value

    def scaled(self, raw: int) -> float:
        return raw * self.scale + self.offset

    def read(self, data: Payload) -> float:
        """The scaled value, as cantools' decode gives it."""
        return self.raw(data) * self.scale + self.offset

    def in_range(self, value: float) -> bool:
        return self.lo <= value <= self.hi


def _message(db: Database, name: str, path: str) -> DbcMessage:
    try:
        return db.get_message_by_name(name)
    except KeyError:
        raise DbcError(f"DBC {path} has no message {name}") from None


def _signal(msg: DbcMessage, name: str, path: str) -> SignalReader:
    try:
        return SignalReader(msg, msg.get_signal_by_name(name), path)
    except KeyError:
        raise DbcError(f"DBC {path}: {msg.name} has no signal {name}") from None


def _length_error(msg: DbcMessage, can_id: int, data: Payload, extended: bool = False) -> Outcome:
    where = f"0x{can_id:08X}" if extended else f"0x{can_id:X}"
    return Outcome("length", detail=f"{msg.name} {where}: {len(data)} bytes, DBC says {msg.length}")


def _ignored(_data: Payload) -> Outcome:
    return IGNORED


class ToyotaDecoder:
    """SPEED (checksum verified) or WHEEL_SPEEDS (mean) for the speed, KINEMATICS for the yaw rate."""

    def __init__(self, db: Database, source: Literal["SPEED", "WHEEL_SPEEDS"] = "SPEED", path: str = "") -> None:
        self.speed = _message(db, TOYOTA_SPEED, path)
        self.wheels = _message(db, TOYOTA_WHEELS, path)
        self.source = source
        self.yaw: DbcMessage | None = None
        self._yaw_sig: SignalReader | None = None
        try:
            self.yaw = db.get_message_by_name(TOYOTA_YAW)
            self._yaw_sig = SignalReader(self.yaw, self.yaw.get_signal_by_name("YAW_RATE"), path)
        except KeyError:
            self.yaw = None
        self._speed_sig = _signal(self.speed, "SPEED", path)
        self._has_checksum = any(s.name == "CHECKSUM" for s in self.speed.signals)
        self._wheel_sigs = [_signal(self.wheels, n, path) for n in WHEEL_SIGNALS]
        chosen = self.speed if source == TOYOTA_SPEED else self.wheels
        self._handlers: dict[int, Handler] = {self.speed.frame_id: _ignored, self.wheels.frame_id: _ignored}
        self._handlers[chosen.frame_id] = self._decode_speed if source == TOYOTA_SPEED else self._decode_wheels
        self._used = [self.speed.frame_id, self.wheels.frame_id]  # the other one is counted as ignored
        if self.yaw is not None:
            self._handlers[self.yaw.frame_id] = self._decode_yaw
            self._used.append(self.yaw.frame_id)
        self._speed_name = f"{self.speed.name}.SPEED"
        self._wheels_name = f"{self.wheels.name}.mean"
        self._yaw_name = "" if self.yaw is None else f"{self.yaw.name}.YAW_RATE"

    def route(self, can_id: int, extended: bool) -> Handler | None:
        """The handler of a frame id's payloads; None for an id this protocol does not know."""
        return None if extended else self._handlers.get(can_id)

    def can_filters(self) -> list[CanFilter]:
        """python-can filters passing the Toyota messages: SPEED, WHEEL_SPEEDS (the one not configured is counted
        as ignored, not decoded) and the yaw rate."""
        return [{"can_id": i, "can_mask": STANDARD_MASK, "extended": False} for i in self._used]

    def decode(self, can_id: int, data: Payload, extended: bool) -> Outcome:
        handler = self.route(can_id, extended)
        return UNKNOWN if handler is None else handler(data)

    def _decode_speed(self, data: Payload) -> Outcome:
        msg = self.speed
        if len(data) != msg.length:
            return _length_error(msg, msg.frame_id, data)
        if self._has_checksum:
            expect = toyota_checksum(msg.frame_id, data)
            if data[-1] != expect:
                return Outcome(
                    "checksum", detail=f"{msg.name} 0x{msg.frame_id:X}: checksum 0x{data[-1]:02X} != 0x{expect:02X}"
                )
        sig = self._speed_sig
        kmh = float(sig.read(data))
        if not sig.lo <= kmh <= sig.hi:
            return Outcome("range", detail=f"{msg.name}.SPEED {kmh} km/h outside the DBC range")
        return Outcome("speed", kmh / KMH_PER_MPS, None, self._speed_name)

    def _decode_wheels(self, data: Payload) -> Outcome:
        msg = self.wheels
        if len(data) != msg.length:
            return _length_error(msg, msg.frame_id, data)
        total = 0.0
        for sig in self._wheel_sigs:
            v = float(sig.read(data))
            if not sig.lo <= v <= sig.hi:
                return Outcome("range", detail=f"{msg.name}.{sig.name} {v} km/h outside the DBC range")
            total += v
        return Outcome("speed", total / len(self._wheel_sigs) / KMH_PER_MPS, None, self._wheels_name)

    def _decode_yaw(self, data: Payload) -> Outcome:
        msg, sig = self.yaw, self._yaw_sig
        assert msg is not None and sig is not None
        if len(data) != msg.length:
            return _length_error(msg, msg.frame_id, data)
        return Outcome("yaw", None, math.radians(float(sig.read(data))), self._yaw_name)


class J1939Decoder:
    """CCVS1 wheel-based speed by PGN (any priority) from one source address."""

    def __init__(self, db: Database, source_address: int, path: str = "") -> None:
        by_pgn = {j1939_pgn(m.frame_id): m for m in db.messages if m.is_extended_frame}
        if CCVS1_PGN not in by_pgn:
            raise DbcError(f"DBC {path} has no message with PGN {CCVS1_PGN} (CCVS1)")
        self.ccvs1 = by_pgn[CCVS1_PGN]
        self._sig = _signal(self.ccvs1, CCVS1_SPEED, path)
        self.source_address = source_address
        self._signal_name = f"{self.ccvs1.name}.{CCVS1_SPEED}"

    def route(self, can_id: int, extended: bool) -> Handler | None:
        """The handler of a frame id's payloads; None for an id that is not CCVS1."""
        if not extended or j1939_pgn(can_id) != CCVS1_PGN:
            return None
        if can_id & 0xFF != self.source_address:
            other = Outcome("other_source", detail=f"CCVS1 from source address 0x{can_id & 0xFF:02X}")
            return lambda _data: other
        return lambda data: self._decode(can_id, data)

    def can_filters(self) -> list[CanFilter]:
        """A python-can filter passing CCVS1 of every priority and source address (other sources are counted)."""
        return [{"can_id": CCVS1_PGN << 8, "can_mask": PGN_MASK, "extended": True}]

    def decode(self, can_id: int, data: Payload, extended: bool) -> Outcome:
        handler = self.route(can_id, extended)
        return UNKNOWN if handler is None else handler(data)

    def _decode(self, can_id: int, data: Payload) -> Outcome:
        msg, sig = self.ccvs1, self._sig
        if len(data) != msg.length:
            return _length_error(msg, can_id, data, extended=True)
        raw = sig.raw(data)
        if j1939_not_available(raw, sig.bits):
            return Outcome("not_available", detail=f"{msg.name}.{sig.name} raw 0x{raw:X}")
        kmh = float(sig.scaled(raw))
        if not sig.lo <= kmh <= sig.hi:
            return Outcome("range", detail=f"{msg.name}.{sig.name} {kmh} km/h outside the DBC range")
        return Outcome("speed", kmh / KMH_PER_MPS, None, self._signal_name)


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
