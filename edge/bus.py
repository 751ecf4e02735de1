"""The Zenoh bus: a session from the vehicle config, typed publishers and subscribers, liveliness.

Sessions are peers with multicast scouting off: each long-running process listens on its own loopback
endpoint from ``[bus.endpoints]`` and connects to all the others (retrying in the background), so any subset
of processes finds the rest without a router. Tools (echo, health, tests) connect and listen on nothing.
Subscribers never work in Zenoh's callback thread: the callback stores the raw bytes in a bounded buffer and
a worker decodes them. A service worker declares its subscriptions in one :class:`Inbox` (one condition for all
of them): side streams drained to their handlers, then the next primary message, or a timeout. Tools and tests
use a lone :class:`Subscription` and its :meth:`Subscription.recv`.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any, Generic, TypeVar, overload

import zenoh

from edge.config import Config
from edge.messages import Message, MessageDecodeError, decode, decode_any, encode

log = logging.getLogger("edge.bus")

M = TypeVar("M", bound=Message)
P = TypeVar("P", bound=Message)  # the message type of an inbox's primary stream(s)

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


_Item = tuple[str, bytes, int]  # key expression, payload bytes, host monotonic arrival ns


class Subscription(Generic[M]):
    """A subscriber whose Zenoh callback only buffers bytes; the worker decodes in its own thread.

    latest=True keeps only the newest ``depth`` samples (frames, scans: latest wins); otherwise a bounded
    FIFO of ``depth`` samples, counting what overflowed in ``dropped``. Undecodable samples are counted in
    ``decode_errors`` and logged with their key expression. Alone (:meth:`Bus.subscribe`) it waits on a
    condition of its own with :meth:`recv`; in an :class:`Inbox` it shares the inbox's condition.
    """

    def __init__(
        self,
        session: zenoh.Session,
        keyexpr: str,
        cls: type[M] | None,
        latest: bool,
        depth: int,
        cond: threading.Condition | None = None,
    ) -> None:
        self.keyexpr = keyexpr
        self.cls = cls
        self.latest = latest
        self._buf: deque[_Item] = deque(maxlen=depth)
        self._cond = cond if cond is not None else threading.Condition()
        self.received = 0
        self.dropped = 0
        self.decode_errors = 0
        self.last_error = ""
        self._errors_reported = 0
        self._sub = session.declare_subscriber(keyexpr, self._on_sample)

    def _on_sample(self, sample: zenoh.Sample) -> None:  # Zenoh's thread: copy and hand over, nothing more
        item = (str(sample.key_expr), sample.payload.to_bytes(), time.monotonic_ns())
        with self._cond:
            if len(self._buf) == self._buf.maxlen and not self.latest:
                self.dropped += 1
            self._buf.append(item)
            self.received += 1
            self._cond.notify_all()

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
                item = self._buf.popleft()
            got = self._decode(item)
            if got is not None:
                return got

    def drain(self) -> Iterator[Received[M]]:
        """Every message buffered now, without waiting."""
        while (item := self.recv(timeout=0)) is not None:
            yield item

    def pending(self) -> int:
        with self._cond:
            return len(self._buf)

    def new_decode_errors(self) -> int:
        """How many samples failed to decode since the last call (``decode_errors`` itself keeps counting)."""
        n = self.decode_errors - self._errors_reported
        self._errors_reported = self.decode_errors
        return n

    def close(self) -> None:
        self._sub.undeclare()

    def _head_arrival(self) -> int | None:
        """The arrival time of the oldest buffered sample (the caller holds the condition)."""
        return self._buf[0][2] if self._buf else None

    def _pop(self) -> _Item:
        """The oldest buffered sample (the caller holds the condition and has seen one is there)."""
        return self._buf.popleft()

    def _decode(self, item: _Item) -> Received[M] | None:
        """The sample decoded, or None (counted and logged) when it does not decode."""
        key, data, arrival = item
        try:
            msg = decode(data, self.cls) if self.cls is not None else decode_any(data)
        except MessageDecodeError as exc:
            self.decode_errors += 1
            self.last_error = f"{key}: {exc}"
            log.warning("decode failed key=%s bytes=%d error=%s", key, len(data), exc)
            return None
        return Received(key, msg, arrival)  # type: ignore[arg-type]


class Inbox(Generic[P]):
    """The subscriptions of one worker behind one condition: side streams, each with its handler, and the
    primary stream(s) the worker waits for.

    :meth:`next` first drains every side stream (stream by stream in the order they were declared, each in
    arrival order, each message to its handler in the worker's thread), then returns the oldest primary message
    (by arrival, across primary streams), or None at the timeout; a sample arriving on any stream wakes the
    wait, so side messages that came in while waiting are handled before the primary message is returned (a
    sweep is deskewed with the odometry that arrived before it). The Zenoh callbacks still only copy bytes and
    notify; decoding and handlers run in the worker. Each :class:`Subscription` keeps its own buffer (FIFO or
    latest-wins, its own depth) and counters.
    """

    def __init__(self, bus: Bus, cls: type[P]) -> None:
        self.cls = cls
        self._bus = bus
        self._cond = threading.Condition()
        self._primary: list[Subscription[P]] = []
        self._side: list[tuple[Subscription[Any], Callable[[Received[Any]], None]]] = []
        self.subscriptions: list[Subscription[Any]] = []  # every one, in the order declared

    def primary(self, keyexpr: str, *, latest: bool = False, depth: int | None = None) -> Subscription[P]:
        """A stream :meth:`next` returns messages of (FIFO, or latest-wins with ``latest``)."""
        sub = self._bus._subscription(keyexpr, self.cls, latest, depth, self._cond)
        self._primary.append(sub)
        self.subscriptions.append(sub)
        return sub

    def side(
        self,
        keyexpr: str,
        cls: type[M],
        on: Callable[[Received[M]], None],
        *,
        latest: bool = False,
        depth: int | None = None,
    ) -> Subscription[M]:
        """A stream whose messages go to ``on`` whenever the inbox drains (before each primary message)."""
        sub = self._bus._subscription(keyexpr, cls, latest, depth, self._cond)
        self._side.append((sub, on))
        self.subscriptions.append(sub)
        return sub

    def drain(self) -> int:
        """Every side message buffered now to its handler, without waiting; how many were handled."""
        n = 0
        for sub, on in self._side:
            for item in sub.drain():
                on(item)
                n += 1
        return n

    def next(self, timeout: float) -> Received[P] | None:
        """The side streams drained, then the oldest primary message; None when ``timeout`` seconds pass
        without one (the side streams are drained before it returns either way)."""
        deadline = time.monotonic() + timeout
        while True:
            self.drain()
            with self._cond:
                sub = self._oldest_primary()
                if sub is None:
                    remaining = deadline - time.monotonic()
                    if remaining <= 0:
                        return None
                    self._cond.wait_for(self._any_buffered, remaining)
                    continue
                item = sub._pop()
            got = sub._decode(item)
            if got is not None:
                return got

    def buffered(self) -> Iterator[Received[P]]:
        """Every primary message buffered now, oldest first, without waiting (side streams drained before
        each, as :meth:`next` does)."""
        while (item := self.next(0)) is not None:
            yield item

    def drain_until(self, done: Callable[[], bool], timeout: float) -> bool:
        """Side messages to their handlers as they arrive until ``done()`` or ``timeout`` seconds pass; primary
        messages stay buffered. Whether ``done()`` held."""
        deadline = time.monotonic() + timeout
        while True:
            self.drain()
            if done():
                return True
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return False
            with self._cond:
                self._cond.wait_for(self._side_buffered, remaining)

    def new_decode_errors(self) -> list[tuple[str, int]]:
        """(last error, count) of each subscription with samples that failed to decode since the last call."""
        out = []
        for sub in self.subscriptions:
            n = sub.new_decode_errors()
            if n:
                out.append((sub.last_error, n))
        return out

    def _oldest_primary(self) -> Subscription[P] | None:
        """The primary subscription whose oldest sample arrived first (the caller holds the condition)."""
        best: Subscription[P] | None = None
        best_ns = 0
        for sub in self._primary:
            ns = sub._head_arrival()
            if ns is not None and (best is None or ns < best_ns):
                best, best_ns = sub, ns
        return best

    def _any_buffered(self) -> bool:
        return any(sub._buf for sub in self.subscriptions)

    def _side_buffered(self) -> bool:
        return any(sub._buf for sub, _ in self._side)


class Publication(Generic[M]):
    """A typed publisher. latest=True: congestion control DROP (frames, scans); else BLOCK, reliable."""

    def __init__(self, bus: Bus, keyexpr: str, cls: type[M], latest: bool) -> None:
        self.keyexpr = keyexpr
        self.cls = cls
        self.latest = latest
        self._bus = bus
        self._pub = bus.session.declare_publisher(
            keyexpr,
            congestion_control=zenoh.CongestionControl.DROP if latest else zenoh.CongestionControl.BLOCK,
            reliability=zenoh.Reliability.RELIABLE,
            priority=zenoh.Priority.DATA if latest else zenoh.Priority.DATA_HIGH,
        )
        self.sent = 0
        self.bytes = 0
        self.last_seq = -1  # the header seq of the newest message put (-1: none yet)

    def put(self, msg: M) -> None:
        if not isinstance(msg, self.cls):
            raise TypeError(f"{self.keyexpr} carries {self.cls.__name__}, not {type(msg).__name__}")
        data = encode(msg)
        self._pub.put(self._bus.payload(data, block=not self.latest))
        self.last_seq = msg.seq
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
        # the shared-memory pool, made on the first large payload: a process that sends none maps none
        self._shm: Any = None
        self._shm_wanted = cfg.bus.shared_memory
        self._closeables: list[Subscription[Any] | Publication[Any] | zenoh.LivelinessToken] = []
        self._closed = False

    @property
    def shared_memory(self) -> bool:
        """Whether large payloads go through shared memory (configured, and the pool could be made so far)."""
        return self._shm_wanted

    def _pool(self) -> Any:
        """The shared-memory pool, made now if need be; None when it cannot be (no /dev/shm, a limit): then
        large payloads are copied, with one warning."""
        if self._shm is None and self._shm_wanted:
            from zenoh import shm

            try:
                self._shm = shm.ShmProvider.default_backend(self.cfg.bus.shm_pool_bytes)
            except (zenoh.ZError, OSError, RuntimeError, ValueError) as exc:
                self._shm_wanted = False
                log.warning("shared memory unavailable (%s): large payloads are copied", exc)
        return self._shm

    def payload(self, data: bytes, *, block: bool = False) -> bytes | zenoh.ZBytes:
        """``data`` as a Zenoh payload: in a shared-memory buffer when enabled and large, else as is. With the
        pool full, ``block`` waits for buffers to come back (reliable streams); otherwise (latest-wins: frames,
        scans) it does not wait and sends a copy."""
        if not self._shm_wanted or len(data) < SHM_THRESHOLD_BYTES:
            return data
        pool = self._pool()
        if pool is None:
            return data
        from zenoh import shm

        policy = shm.BlockOn(shm.GarbageCollect()) if block else shm.GarbageCollect()
        try:
            buf = pool.alloc(len(data), policy=policy)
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
        """A lone subscription with a condition of its own (tools, tests); a service worker uses :meth:`inbox`."""
        return self._subscription(keyexpr, cls, latest, depth, None)

    @overload
    def inbox(self) -> Inbox[Message]: ...

    @overload
    def inbox(self, primary: type[P]) -> Inbox[P]: ...

    def inbox(self, primary: type[Any] = Message) -> Inbox[Any]:
        """A worker's inbox; ``primary`` is the message type of the stream(s) it waits for (none: side only)."""
        return Inbox(self, primary)

    def _subscription(
        self,
        keyexpr: str,
        cls: type[M] | None,
        latest: bool,
        depth: int | None,
        cond: threading.Condition | None,
    ) -> Subscription[M]:
        """A subscription (a FIFO of 10,000 or a latest-value ring of 2 unless ``depth``), closed with the bus."""
        sub: Subscription[M] = Subscription(
            self.session, keyexpr, cls, latest, depth if depth is not None else (2 if latest else 10_000), cond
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
        self._shm = None  # the pool's segment is released with the provider

    def __enter__(self) -> Bus:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
