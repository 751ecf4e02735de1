"""The Zenoh bus: a session from the vehicle config, typed publishers and subscribers, liveliness.

Sessions are peers with multicast scouting off: each long-running process listens on its own loopback
endpoint from ``[bus.endpoints]`` and connects to all the others (retrying in the background), so any subset
of processes finds the rest without a router. Tools (echo, health, tests) connect and listen on nothing.
Subscribers never work in Zenoh's callback thread: the callback stores the raw bytes in a bounded buffer and
a worker decodes them with :meth:`Subscription.recv`.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any, Generic, TypeVar

import zenoh

from edge.config import Config
from edge.messages import Message, MessageDecodeError, decode, decode_any, encode

log = logging.getLogger("edge.bus")

M = TypeVar("M", bound=Message)

SHM_THRESHOLD_BYTES = 64 * 1024  # payloads at least this large go through shared memory when enabled


def zenoh_config(cfg: Config, process: str | None) -> zenoh.Config:
    """The Zenoh config of a process (None for a tool that listens on nothing)."""
    listen = [cfg.bus.endpoints[process]] if process is not None and process in cfg.bus.endpoints else []
    connect = [ep for name, ep in cfg.bus.endpoints.items() if name != process]
    zc = zenoh.Config()
    zc.insert_json5("mode", '"peer"')
    zc.insert_json5("listen/endpoints", json.dumps(listen))
    zc.insert_json5("connect/endpoints", json.dumps(connect))
    zc.insert_json5("connect/timeout_ms", "-1")
    zc.insert_json5("connect/exit_on_failure", "false")
    zc.insert_json5("connect/retry", '{"period_init_ms": 200, "period_max_ms": 1000, "period_increase_factor": 2}')
    zc.insert_json5("scouting/multicast/enabled", "false")
    zc.insert_json5("scouting/gossip/enabled", "true")
    zc.insert_json5("transport/shared_memory/enabled", "true" if cfg.bus.shared_memory else "false")
    return zc


@dataclass
class Received(Generic[M]):
    """A decoded message with the key it arrived on and the host monotonic time of its arrival."""

    key: str
    msg: M
    arrival_mono_ns: int


class Subscription(Generic[M]):
    """A subscriber whose Zenoh callback only buffers bytes; :meth:`recv` decodes in the caller's thread.

    latest=True keeps only the newest ``depth`` samples (frames, scans: latest wins); otherwise a bounded
    FIFO of ``depth`` samples, counting what overflowed in ``dropped``. Undecodable samples are counted in
    ``decode_errors`` and logged with their key expression.
    """

    def __init__(self, session: zenoh.Session, keyexpr: str, cls: type[M] | None, latest: bool, depth: int) -> None:
        self.keyexpr = keyexpr
        self.cls = cls
        self.latest = latest
        self._buf: deque[tuple[str, bytes, int]] = deque(maxlen=depth)
        self._cond = threading.Condition()
        self.received = 0
        self.dropped = 0
        self.decode_errors = 0
        self.last_error = ""
        self._sub = session.declare_subscriber(keyexpr, self._on_sample)

    def _on_sample(self, sample: zenoh.Sample) -> None:  # Zenoh's thread: copy and hand over, nothing more
        item = (str(sample.key_expr), sample.payload.to_bytes(), time.monotonic_ns())
        with self._cond:
            if len(self._buf) == self._buf.maxlen and not self.latest:
                self.dropped += 1
            self._buf.append(item)
            self.received += 1
            self._cond.notify()

    def recv(self, timeout: float | None = None) -> Received[M] | None:
        """The next decodable message, or None when ``timeout`` seconds pass without one."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            with self._cond:
                while not self._buf:
                    remaining = None if deadline is None else deadline - time.monotonic()
                    if remaining is not None and remaining <= 0:
                        return None
                    self._cond.wait(remaining)
                key, data, arrival = self._buf.popleft()
            try:
                msg = decode(data, self.cls) if self.cls is not None else decode_any(data)
            except MessageDecodeError as exc:
                self.decode_errors += 1
                self.last_error = f"{key}: {exc}"
                log.warning("decode failed key=%s bytes=%d error=%s", key, len(data), exc)
                continue
            return Received(key, msg, arrival)  # type: ignore[arg-type]

    def drain(self) -> Iterator[Received[M]]:
        """Every message buffered now, without waiting."""
        while (item := self.recv(timeout=0)) is not None:
            yield item

    def pending(self) -> int:
        with self._cond:
            return len(self._buf)

    def close(self) -> None:
        self._sub.undeclare()


class Publication(Generic[M]):
    """A typed publisher. latest=True: congestion control DROP (frames, scans); else BLOCK, reliable."""

    def __init__(self, bus: Bus, keyexpr: str, cls: type[M], latest: bool) -> None:
        self.keyexpr = keyexpr
        self.cls = cls
        self._bus = bus
        self._pub = bus.session.declare_publisher(
            keyexpr,
            congestion_control=zenoh.CongestionControl.DROP if latest else zenoh.CongestionControl.BLOCK,
            reliability=zenoh.Reliability.RELIABLE,
            priority=zenoh.Priority.DATA if latest else zenoh.Priority.DATA_HIGH,
        )
        self.sent = 0
        self.bytes = 0

    def put(self, msg: M) -> None:
        if not isinstance(msg, self.cls):
            raise TypeError(f"{self.keyexpr} carries {self.cls.__name__}, not {type(msg).__name__}")
        data = encode(msg)
        self._pub.put(self._bus.payload(data))
        self.sent += 1
        self.bytes += len(data)

    def close(self) -> None:
        self._pub.undeclare()


class Bus:
    """One Zenoh session for a process, opened from the vehicle config."""

    def __init__(self, cfg: Config, process: str | None) -> None:
        self.cfg = cfg
        self.vehicle = cfg.vehicle.id
        self.process = process
        self.session = zenoh.open(zenoh_config(cfg, process))
        self._shm: Any = None
        if cfg.bus.shared_memory:
            from zenoh import shm

            self._shm = shm.ShmProvider.default_backend(cfg.bus.shm_pool_bytes)
        self._closeables: list[Subscription[Any] | Publication[Any] | zenoh.LivelinessToken] = []
        self._closed = False

    @property
    def shared_memory(self) -> bool:
        return self._shm is not None

    def payload(self, data: bytes) -> bytes | zenoh.ZBytes:
        """``data`` as a Zenoh payload: in a shared-memory buffer when enabled and large, else as is."""
        if self._shm is None or len(data) < SHM_THRESHOLD_BYTES:
            return data
        from zenoh import shm

        try:
            buf = self._shm.alloc(len(data), policy=shm.BlockOn(shm.GarbageCollect()))
        except zenoh.ZError as exc:  # pool exhausted: fall back to a normal copy
            log.warning("shared memory allocation failed bytes=%d error=%s", len(data), exc)
            return data
        buf[0 : len(data)] = data
        return zenoh.ZBytes(buf)

    def publisher(self, keyexpr: str, cls: type[M], *, latest: bool = False) -> Publication[M]:
        pub = Publication(self, keyexpr, cls, latest)
        self._closeables.append(pub)
        return pub

    def subscribe(
        self, keyexpr: str, cls: type[M] | None = None, *, latest: bool = False, depth: int | None = None
    ) -> Subscription[M]:
        sub: Subscription[M] = Subscription(
            self.session, keyexpr, cls, latest, depth if depth is not None else (2 if latest else 10_000)
        )
        self._closeables.append(sub)
        return sub

    def declare_token(self, keyexpr: str) -> zenoh.LivelinessToken:
        token = self.session.liveliness().declare_token(keyexpr)
        self._closeables.append(token)
        return token

    def alive(self, keyexpr: str, timeout: float = 1.0) -> list[str]:
        """Key expressions of the liveliness tokens alive now under ``keyexpr``."""
        replies = self.session.liveliness().get(keyexpr, timeout=timeout)
        return sorted(str(r.ok.key_expr) for r in replies if r.ok is not None)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        for c in reversed(self._closeables):
            try:
                c.undeclare() if isinstance(c, zenoh.LivelinessToken) else c.close()
            except zenoh.ZError as exc:
                log.debug("undeclare failed: %s", exc)
        self.session.close()

    def __enter__(self) -> Bus:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
