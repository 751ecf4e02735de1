"""Recording what the tracker consumes (fixes, speeds, time status, observations and the pipelines' coverage
watermarks) during a simulated drive.

The evaluation replays the recording offline through the tracker's engine once per pipeline (fusion only,
mono only) so each pipeline is scored on its own, while the real tracker process writes the real queue
(`both`). The file is a sequence of length-prefixed message bytes, in arrival order.
"""

from __future__ import annotations

import struct
import threading
from collections.abc import Iterator
from pathlib import Path

from edge import keys
from edge.bus import Bus, Subscription
from edge.messages import Message, decode_any, encode

_LEN = struct.Struct("<I")


class BusRecorder:
    """Subscribes to the tracker's inputs and keeps every message, in arrival order, in a worker thread."""

    def __init__(self, bus: Bus) -> None:
        v = bus.vehicle
        prefix = f"{keys.PREFIX}/{v}"
        self._subs: list[Subscription[Message]] = [
            bus.subscribe(f"{prefix}/gnss/*/fix", None),
            bus.subscribe(f"{prefix}/gnss/*/time", None),
            bus.subscribe(f"{prefix}/vehicle/*/speed", None),
            bus.subscribe(f"{prefix}/observation/*/pothole", None),
            # after the observations: a watermark arriving at the same instant as one sorts behind it
            bus.subscribe(f"{prefix}/observation/*/coverage", None),
        ]
        self.items: list[tuple[int, Message]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="bus-record", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            got = False
            for sub in self._subs:
                for item in sub.drain():
                    self.items.append((item.arrival_mono_ns, item.msg))
                    got = True
            if not got:
                self._stop.wait(0.01)

    def stop(self) -> list[Message]:
        """Stop recording; the messages in arrival order."""
        self._stop.set()
        self._thread.join(2.0)
        for sub in self._subs:
            for item in sub.drain():
                self.items.append((item.arrival_mono_ns, item.msg))
        self.items.sort(key=lambda x: x[0])
        return [m for _, m in self.items]


def save(messages: list[Message], path: Path) -> None:
    with path.open("wb") as f:
        for m in messages:
            data = encode(m)
            f.write(_LEN.pack(len(data)))
            f.write(data)


def load(path: Path) -> Iterator[Message]:
    data = path.read_bytes()
    i = 0
    while i + _LEN.size <= len(data):
        (n,) = _LEN.unpack_from(data, i)
        i += _LEN.size
        yield decode_any(data[i : i + n])
        i += n
