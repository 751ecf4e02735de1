"""The 1 Hz health message every process publishes."""

from __future__ import annotations

from typing import Literal

import msgspec

from edge.messages.base import Message

HealthState = Literal["starting", "ok", "degraded", "error", "stopping"]


class RealTime(msgspec.Struct, kw_only=True, forbid_unknown_fields=True):
    """How a process keeps up with its input, counted since it started (``unit`` says what is counted).

    received: inputs that reached the process; processed: inputs it worked through; dropped: inputs lost against
    its will (a FIFO overflow, a gap in the publisher's sequence numbers: what travels latest-wins upstream and
    never arrived); shed: inputs left out on purpose to keep up (latest-wins, every k-th frame, load shedding);
    published: a driver's output count (what its consumers should have received); lag_s / lag_max_s: how far the
    newest processed input's stamp lies behind the host clock, now and at worst; shedding: what is being shed
    now and why ("" when nothing is).
    """

    unit: str
    received: int = 0
    processed: int = 0
    dropped: int = 0
    shed: int = 0
    published: int = 0
    lag_s: float = 0.0
    lag_max_s: float = 0.0
    shedding: str = ""


class Health(Message, tag="Health"):
    """A process's state: input and output rates (Hz), error counts by kind, the last error, the device state."""

    process: str
    state: HealthState
    pid: int
    uptime_s: float
    device_state: str = "n/a"
    input_rates: dict[str, float] = {}
    output_rates: dict[str, float] = {}
    errors: dict[str, int] = {}
    last_error: str = ""
    status: str = ""
    realtime: RealTime | None = None
