"""The 1 Hz health message every process publishes."""

from __future__ import annotations

from typing import Literal

from edge.messages.base import Message

HealthState = Literal["starting", "ok", "degraded", "error", "stopping"]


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
