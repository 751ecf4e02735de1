"""The common header, the array container and the one decode error of every message."""

from __future__ import annotations

from typing import Literal

import msgspec
import numpy as np

SCHEMA_VERSION = 1

# Which clock a message's stamp_ns came from.
#   gnss: GNSS (UTC) time from the receiver;  pps: a sensor's own clock disciplined by PPS;
#   device: a sensor's own clock, not synchronised;  host: the host's wall clock at receipt.
Clock = Literal["gnss", "pps", "device", "host"]

# dtypes an Array may carry (all little-endian on the wire).
_ALLOWED_DTYPES = frozenset(
    {"uint8", "int8", "uint16", "int16", "uint32", "int32", "uint64", "int64", "float32", "float64", "bool"}
)
_MAX_NDIM = 4


class MessageDecodeError(ValueError):
    """Bytes that are not a valid message of the expected type (the only error a decoder raises)."""


class Array(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """A numpy array on the wire: raw little-endian bytes with their dtype and shape beside them."""

    dtype: str
    shape: tuple[int, ...]
    data: bytes

    def __post_init__(self) -> None:
        if self.dtype not in _ALLOWED_DTYPES:
            raise ValueError(f"unsupported array dtype {self.dtype!r}")
        if len(self.shape) > _MAX_NDIM or any(d < 0 for d in self.shape):
            raise ValueError(f"bad array shape {self.shape!r}")
        count = 1
        for d in self.shape:
            count *= d
        expected = count * np.dtype(self.dtype).itemsize
        if expected != len(self.data):
            raise ValueError(
                f"array of dtype {self.dtype} and shape {self.shape} needs {expected} bytes, got {len(self.data)}"
            )

    @classmethod
    def from_numpy(cls, arr: np.ndarray) -> Array:
        a = np.ascontiguousarray(arr)
        if a.dtype.byteorder == ">":
            a = a.astype(a.dtype.newbyteorder("<"))
        return cls(dtype=a.dtype.name, shape=tuple(int(d) for d in a.shape), data=a.tobytes())

    def to_numpy(self) -> np.ndarray:
        """A read-only view of the bytes (no copy)."""
        return np.frombuffer(self.data, dtype=np.dtype(self.dtype).newbyteorder("<")).reshape(self.shape)

    @property
    def nbytes(self) -> int:
        return len(self.data)


def empty_array(dtype: str, *shape: int) -> Array:
    return Array.from_numpy(np.zeros(shape, dtype=dtype))


class Message(msgspec.Struct, kw_only=True, tag_field="type", forbid_unknown_fields=True):
    """The header every message carries.

    stamp_ns: UTC ns of the measurement (sensor/GNSS time when known, else host wall time);
    recv_mono_ns: host CLOCK_MONOTONIC ns at receipt; seq: per-publisher sequence number;
    source: the publishing process and sensor (e.g. "driver-gps-main"); clock: where stamp_ns came from.
    """

    schema: int = SCHEMA_VERSION
    stamp_ns: int
    recv_mono_ns: int
    seq: int
    source: str
    clock: Clock = "host"
