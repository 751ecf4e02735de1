"""Recording every process's health during a simulated run: the last Health of each process (its final
counters: the runtime publishes one more Health after the worker has returned, edge/runtime.py) and the CPUs
each process's threads were allowed to run on, read from /proc while it ran.

The recorder subscribes to ``pothole/v1/<vehicle>/health/*/status`` and keeps, per process, the message with
the highest sequence number. Each time a process reports (at most every ``affinity_every_s`` per process) it
reads ``Cpus_allowed_list`` of every thread of the pid in that message, and keeps the union over the run: a
thread that escaped a CPU limit shows as a CPU outside it.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterable

from edge import keys
from edge.bus import Bus
from edge.messages import Health
from tools.sim.cpu_limit import cpus_allowed

AFFINITY_EVERY_S = 2.0


class HealthRecorder:
    """The last Health per process and the union of its threads' allowed CPUs, kept by a worker thread."""

    def __init__(self, bus: Bus, affinity_every_s: float = AFFINITY_EVERY_S) -> None:
        self._sub = bus.subscribe(keys.all_health(bus.vehicle), Health)
        self._every = affinity_every_s
        self._lock = threading.Lock()
        self._last: dict[str, Health] = {}
        self._cpus: dict[str, set[int]] = {}
        self._read_at: dict[str, float] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="health-record", daemon=True)
        self._thread.start()

    def _take(self, msg: Health) -> None:
        name = msg.process
        with self._lock:
            old = self._last.get(name)
            if old is None or old.pid != msg.pid or msg.seq >= old.seq:
                self._last[name] = msg
        now = time.monotonic()
        if now - self._read_at.get(name, -1e9) >= self._every:
            self._read_at[name] = now
            allowed = cpus_allowed(msg.pid)
            if allowed is not None:
                with self._lock:
                    self._cpus.setdefault(name, set()).update(allowed)

    def _run(self) -> None:
        while not self._stop.is_set():
            got = self._sub.recv(timeout=0.1)
            if got is not None:
                self._take(got.msg)

    def latest(self) -> dict[str, Health]:
        """The last Health of each process that reported so far."""
        with self._lock:
            return dict(self._last)

    def wait_final(self, names: Iterable[str], timeout_s: float) -> list[str]:
        """Wait up to ``timeout_s`` until each of ``names`` has sent its stop message (state ``stopping``);
        the names still without one."""
        deadline = time.monotonic() + timeout_s
        while True:
            last = self.latest()
            missing = sorted(n for n in names if n not in last or last[n].state != "stopping")
            if not missing or time.monotonic() >= deadline:
                return missing
            time.sleep(0.05)

    def stop(self) -> tuple[dict[str, Health], dict[str, list[int]]]:
        """Stop recording: the last Health per process, and the CPUs each process's threads were allowed."""
        self._stop.set()
        self._thread.join(2.0)
        for item in self._sub.drain():
            self._take(item.msg)
        with self._lock:
            return dict(self._last), {k: sorted(v) for k, v in self._cpus.items()}
