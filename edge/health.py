"""Health bookkeeping of a process: input/output rates, error counts, last error, device state, real time."""

from __future__ import annotations

import threading
import time
from collections import deque

from edge.messages import HealthState, RealTime


class RateMeter:
    """Events per second over a sliding window."""

    def __init__(self, window_s: float = 5.0) -> None:
        self.window_s = window_s
        self._times: deque[float] = deque()
        self.total = 0

    def tick(self, n: int = 1, now: float | None = None) -> None:
        t = time.monotonic() if now is None else now
        for _ in range(n):
            self._times.append(t)
        self.total += n

    def rate(self, now: float | None = None) -> float:
        t = time.monotonic() if now is None else now
        while self._times and self._times[0] < t - self.window_s:
            self._times.popleft()
        return len(self._times) / self.window_s


class HealthTracker:
    """Thread-safe counters a process updates from its worker; the runtime publishes them at 1 Hz."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.inputs: dict[str, RateMeter] = {}
        self.outputs: dict[str, RateMeter] = {}
        self.errors: dict[str, int] = {}
        self.last_error = ""
        self.device_state = "n/a"
        self.state: HealthState = "starting"
        self.status = ""
        self.realtime: RealTime | None = None

    def input(self, name: str, n: int = 1) -> None:
        with self._lock:
            self.inputs.setdefault(name, RateMeter()).tick(n)

    def output(self, name: str, n: int = 1) -> None:
        with self._lock:
            self.outputs.setdefault(name, RateMeter()).tick(n)

    def error(self, kind: str, message: str, n: int = 1) -> None:
        with self._lock:
            self.errors[kind] = self.errors.get(kind, 0) + n
            self.last_error = f"{kind}: {message}"

    def set_device(self, state: str) -> None:
        with self._lock:
            self.device_state = state

    def set_state(self, state: HealthState, status: str = "") -> None:
        with self._lock:
            self.state = state
            if status:
                self.status = status

    def set_realtime(self, realtime: RealTime) -> None:
        """How the process keeps up with its input (published with every health message, and at stop)."""
        with self._lock:
            self.realtime = realtime

    def snapshot(self) -> tuple[dict[str, float], dict[str, float], dict[str, int], str, str, HealthState, str]:
        with self._lock:
            return (
                {k: round(v.rate(), 3) for k, v in self.inputs.items()},
                {k: round(v.rate(), 3) for k, v in self.outputs.items()},
                dict(self.errors),
                self.last_error,
                self.device_state,
                self.state,
                self.status,
            )
