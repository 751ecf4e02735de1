"""Encoding and decoding of messages (msgpack through msgspec, validated on decode)."""

from __future__ import annotations

from typing import Any, TypeVar

import msgspec

from edge.messages.analysis import Coverage, DetectionBoxes, Observation
from edge.messages.base import SCHEMA_VERSION, Message, MessageDecodeError
from edge.messages.health import Health
from edge.messages.sensors import CameraFrame, GnssFix, LidarPosition, LidarScan, TimeStatus, VehicleSpeed
from edge.messages.tracker import Alert, Pothole

M = TypeVar("M", bound=Message)

MESSAGE_TYPES: tuple[type[Message], ...] = (
    CameraFrame,
    LidarScan,
    LidarPosition,
    GnssFix,
    TimeStatus,
    VehicleSpeed,
    DetectionBoxes,
    Observation,
    Coverage,
    Pothole,
    Alert,
    Health,
)
AnyMessage = (
    CameraFrame
    | LidarScan
    | LidarPosition
    | GnssFix
    | TimeStatus
    | VehicleSpeed
    | DetectionBoxes
    | Observation
    | Coverage
    | Pothole
    | Alert
    | Health
)

_encoder = msgspec.msgpack.Encoder()
_decoders: dict[type, msgspec.msgpack.Decoder[Any]] = {}
_any_decoder: msgspec.msgpack.Decoder[Any] = msgspec.msgpack.Decoder(AnyMessage)


def encode(msg: Message) -> bytes:
    """The wire bytes of a message."""
    return _encoder.encode(msg)


def _check(msg: M) -> M:
    if msg.schema != SCHEMA_VERSION:
        raise MessageDecodeError(f"{type(msg).__name__}: schema version {msg.schema}, expected {SCHEMA_VERSION}")
    return msg


def decode(data: bytes | bytearray | memoryview, cls: type[M]) -> M:
    """Decode bytes as a message of type ``cls``; any failure raises :class:`MessageDecodeError`."""
    dec = _decoders.get(cls)
    if dec is None:
        dec = _decoders[cls] = msgspec.msgpack.Decoder(cls)
    try:
        return _check(dec.decode(data))
    except (msgspec.DecodeError, msgspec.ValidationError) as exc:
        raise MessageDecodeError(f"not a valid {cls.__name__}: {exc}") from None
    except (ValueError, TypeError, OverflowError, RecursionError) as exc:  # defensive: never leak a raw error
        raise MessageDecodeError(f"not a valid {cls.__name__}: {exc}") from None


def decode_any(data: bytes | bytearray | memoryview) -> Message:
    """Decode bytes as whichever message type their tag names."""
    try:
        return _check(_any_decoder.decode(data))
    except (msgspec.DecodeError, msgspec.ValidationError, ValueError, TypeError, OverflowError, RecursionError) as exc:
        raise MessageDecodeError(f"not a valid message: {exc}") from None
