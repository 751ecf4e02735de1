"""Typed messages of Pothole Edge (msgspec Structs, msgpack on the wire, schema-versioned)."""

from edge.messages.analysis import Coverage, DetectionBoxes, Observation
from edge.messages.base import SCHEMA_VERSION, Array, Clock, Message, MessageDecodeError, empty_array
from edge.messages.codec import MESSAGE_TYPES, AnyMessage, decode, decode_any, encode
from edge.messages.health import Health, HealthState, RealTime
from edge.messages.jsonview import to_jsonable
from edge.messages.sensors import (
    CameraFrame,
    FixQuality,
    GnssFix,
    LidarPosition,
    LidarScan,
    PpsState,
    TimeStatus,
    VehicleSpeed,
)
from edge.messages.tracker import Alert, Pothole

__all__ = [
    "MESSAGE_TYPES",
    "SCHEMA_VERSION",
    "Alert",
    "AnyMessage",
    "Array",
    "CameraFrame",
    "Clock",
    "Coverage",
    "DetectionBoxes",
    "FixQuality",
    "GnssFix",
    "Health",
    "HealthState",
    "LidarPosition",
    "LidarScan",
    "Message",
    "MessageDecodeError",
    "Observation",
    "Pothole",
    "PpsState",
    "RealTime",
    "TimeStatus",
    "VehicleSpeed",
    "decode",
    "decode_any",
    "empty_array",
    "encode",
    "to_jsonable",
]
