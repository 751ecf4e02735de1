"""A message as JSON-ready data: header and scalar fields as they are, arrays as dtype and shape."""

from __future__ import annotations

import base64
from typing import Any

import msgspec

from edge.messages.base import Array, Message


def _view(value: Any) -> Any:
    if isinstance(value, Array):
        return {"dtype": value.dtype, "shape": list(value.shape)}
    if isinstance(value, bytes):
        return {"bytes": len(value)}
    if isinstance(value, msgspec.Struct):
        return {f: _view(getattr(value, f)) for f in value.__struct_fields__}
    if isinstance(value, dict):
        return {k: _view(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_view(v) for v in value]
    return value


def to_jsonable(msg: Message) -> dict[str, Any]:
    """{"type": ..., header fields, scalar fields, arrays as {"dtype", "shape"}, bytes as {"bytes": n}}."""
    out: dict[str, Any] = {"type": type(msg).__struct_config__.tag}
    out.update(_view(msg))
    return out


def arrays_of(msg: Message) -> dict[str, Array]:
    """The message's array fields, by name (for `pothole echo --save`)."""
    return {f: v for f in msg.__struct_fields__ if isinstance(v := getattr(msg, f), Array)}


def b64(data: bytes) -> str:
    return base64.b64encode(data).decode("ascii")
