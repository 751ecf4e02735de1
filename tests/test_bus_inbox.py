"""The multiplexed inbox (edge/bus.py) over real Zenoh sessions on loopback: a service's bus receives what a
tool's bus publishes."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
from harness import make_config, tool_bus, wait_for

from edge.bus import Bus, Received, Subscription
from edge.config import load_config
from edge.messages import TimeStatus, VehicleSpeed

PREFIX = "pothole/v1/sim-001/test/inbox"


@dataclass
class Pair:
    """A service's bus (listening on its endpoint) and a tool's bus connected to it."""

    service: Bus
    tool: Bus
    probes: int = field(default=0)

    def routed(self) -> None:
        """Returns once the tool's bus delivers to the subscriptions declared so far on the service's bus: a
        probe subscription declared after them receives."""
        self.probes += 1
        key = f"{PREFIX}/probe/{self.probes}"
        probe = self.service.subscribe(key, VehicleSpeed)
        pub = self.tool.publisher(key, VehicleSpeed)

        def delivered() -> bool:
            pub.put(speed(0))
            return probe.recv(timeout=0.05) is not None

        assert wait_for(delivered, 20), "the tool's bus never reached the service's bus"


@pytest.fixture
def pair(tmp_path: Path) -> Iterator[Pair]:
    path = make_config(tmp_path)
    service = Bus(load_config(path), "service-tracker")
    tool = tool_bus(path)
    try:
        yield Pair(service, tool)
    finally:
        tool.close()
        service.close()


def put_and_wait(put: Callable[[Any], None], msg: Any, sub: Subscription[Any]) -> None:
    """``msg`` published and arrived at ``sub`` (so what is published next arrives after it)."""
    before = sub.received
    put(msg)
    assert wait_for(lambda: sub.received > before, 10)


def speed(seq: int) -> VehicleSpeed:
    return VehicleSpeed(stamp_ns=seq, recv_mono_ns=0, seq=seq, source="test", speed_mps=seq * 0.5)


def status(seq: int) -> TimeStatus:
    return TimeStatus(
        stamp_ns=seq, recv_mono_ns=0, seq=seq, source="test", offset_ns=0, jitter_ns=0, pps="absent", synced=False
    )


def test_side_streams_are_drained_in_order_before_the_primary(pair: Pair) -> None:
    events: list[tuple[str, int]] = []
    inbox = pair.service.inbox(TimeStatus)
    primary = inbox.primary(f"{PREFIX}/primary")
    a = inbox.side(f"{PREFIX}/a", VehicleSpeed, lambda r: events.append(("a", r.msg.seq)))
    b = inbox.side(f"{PREFIX}/b", VehicleSpeed, lambda r: events.append(("b", r.msg.seq)))
    pair.routed()
    pub_p = pair.tool.publisher(f"{PREFIX}/primary", TimeStatus)
    pub_a = pair.tool.publisher(f"{PREFIX}/a", VehicleSpeed)
    pub_b = pair.tool.publisher(f"{PREFIX}/b", VehicleSpeed)
    for i in range(3):
        pub_b.put(speed(100 + i))
    pub_p.put(status(1))
    for i in range(5):
        pub_a.put(speed(i))
    assert wait_for(lambda: a.pending() == 5 and b.pending() == 3 and primary.pending() == 1, 10)

    got = inbox.next(timeout=1.0)
    assert got is not None and got.msg.seq == 1 and got.key == f"{PREFIX}/primary"
    # every side message was handled before the primary came back: stream by stream as declared, each in order
    assert events == [("a", i) for i in range(5)] + [("b", 100 + i) for i in range(3)]
    assert (a.received, b.received, primary.received) == (5, 3, 1)
    assert a.pending() == b.pending() == primary.pending() == 0


def test_timeout_returns_none_after_handling_side_messages(pair: Pair) -> None:
    seen: list[int] = []
    inbox = pair.service.inbox(TimeStatus)
    inbox.primary(f"{PREFIX}/primary")
    inbox.side(f"{PREFIX}/a", VehicleSpeed, lambda r: seen.append(r.msg.seq))
    pair.routed()
    t0 = time.monotonic()
    assert inbox.next(timeout=0.3) is None
    assert 0.3 <= time.monotonic() - t0 < 2.0

    side = pair.tool.publisher(f"{PREFIX}/a", VehicleSpeed)
    side.put(speed(7))
    assert wait_for(lambda: inbox.subscriptions[1].pending() == 1, 10)
    assert inbox.next(timeout=0) is None
    assert seen == [7]


def test_one_wait_wakes_on_any_stream(pair: Pair) -> None:
    handled: list[tuple[int, float]] = []
    inbox = pair.service.inbox(TimeStatus)
    inbox.primary(f"{PREFIX}/primary")
    inbox.side(f"{PREFIX}/a", VehicleSpeed, lambda r: handled.append((r.msg.seq, time.monotonic())))
    pair.routed()
    pub_p = pair.tool.publisher(f"{PREFIX}/primary", TimeStatus)
    pub_a = pair.tool.publisher(f"{PREFIX}/a", VehicleSpeed)
    sent: dict[str, float] = {}

    def publish() -> None:
        time.sleep(0.3)
        pub_a.put(speed(1))
        time.sleep(0.7)
        sent["primary"] = time.monotonic()
        pub_p.put(status(2))

    t = threading.Thread(target=publish)
    t0 = time.monotonic()
    t.start()
    got = inbox.next(timeout=10.0)
    returned = time.monotonic()
    t.join()
    assert got is not None and got.msg.seq == 2
    # the side message woke the wait and was handled while the inbox still waited for the primary
    assert [s for s, _ in handled] == [1]
    assert handled[0][1] < sent["primary"]
    # and the primary woke it too: long before the timeout
    assert returned - t0 < 5.0


def test_primary_streams_come_back_in_arrival_order(pair: Pair) -> None:
    inbox = pair.service.inbox(TimeStatus)
    one = inbox.primary(f"{PREFIX}/one")
    two = inbox.primary(f"{PREFIX}/two")
    pair.routed()
    pub_one = pair.tool.publisher(f"{PREFIX}/one", TimeStatus)
    pub_two = pair.tool.publisher(f"{PREFIX}/two", TimeStatus)
    for seq, pub, sub in ((1, pub_two, two), (2, pub_one, one), (3, pub_two, two), (4, pub_one, one)):
        put_and_wait(pub.put, status(seq), sub)
    got = [(r.key.rsplit("/", 1)[1], r.msg.seq) for r in inbox.buffered()]
    assert got == [("two", 1), ("one", 2), ("two", 3), ("one", 4)]


def test_fifo_overflow_is_counted_and_keeps_the_newest(pair: Pair) -> None:
    inbox = pair.service.inbox(TimeStatus)
    fifo = inbox.primary(f"{PREFIX}/primary", depth=5)
    pair.routed()
    pub = pair.tool.publisher(f"{PREFIX}/primary", TimeStatus)
    for i in range(12):
        pub.put(status(i))
    assert wait_for(lambda: fifo.received == 12, 10)
    assert fifo.dropped == 7 and fifo.pending() == 5
    assert [r.msg.seq for r in inbox.buffered()] == [7, 8, 9, 10, 11]


def test_latest_wins_keeps_the_newest_and_counts_no_drops(pair: Pair) -> None:
    seen: list[int] = []
    inbox = pair.service.inbox(TimeStatus)
    frames = inbox.primary(f"{PREFIX}/primary", latest=True)
    side = inbox.side(f"{PREFIX}/a", VehicleSpeed, lambda r: seen.append(r.msg.seq), latest=True, depth=3)
    pair.routed()
    pub_p = pair.tool.publisher(f"{PREFIX}/primary", TimeStatus)
    pub_a = pair.tool.publisher(f"{PREFIX}/a", VehicleSpeed)
    for i in range(10):
        pub_p.put(status(i))
        pub_a.put(speed(i))
    assert wait_for(lambda: frames.received == 10 and side.received == 10, 10)
    assert frames.dropped == 0 and side.dropped == 0
    assert [r.msg.seq for r in inbox.buffered()] == [8, 9]  # the default latest-value ring of 2
    assert seen == [7, 8, 9]


def test_decode_errors_are_counted_and_skipped(pair: Pair) -> None:
    seen: list[int] = []
    inbox = pair.service.inbox(TimeStatus)
    primary = inbox.primary(f"{PREFIX}/primary")
    side = inbox.side(f"{PREFIX}/a", VehicleSpeed, lambda r: seen.append(r.msg.seq))
    pair.routed()
    pub_p = pair.tool.publisher(f"{PREFIX}/primary", TimeStatus)
    pub_a = pair.tool.publisher(f"{PREFIX}/a", VehicleSpeed)
    put_and_wait(lambda data: pair.tool.session.put(f"{PREFIX}/primary", data), b"not msgpack at all", primary)
    pub_p.put(status(5))
    pub_a.put(speed(1))
    pair.tool.publisher(f"{PREFIX}/a", TimeStatus).put(status(2))  # the wrong type on a typed stream
    pub_a.put(speed(3))
    assert wait_for(lambda: primary.received == 2 and side.received == 3, 10)

    got: Received[TimeStatus] | None = inbox.next(timeout=1.0)
    assert got is not None and got.msg.seq == 5
    assert seen == [1, 3]
    assert primary.decode_errors == 1 and side.decode_errors == 1
    errors = inbox.new_decode_errors()
    assert [n for _, n in errors] == [1, 1]
    assert errors[0][0].startswith(f"{PREFIX}/primary: ") and errors[1][0].startswith(f"{PREFIX}/a: ")
    assert inbox.new_decode_errors() == []  # reported once; the counters themselves keep counting
    assert primary.decode_errors == 1 and side.decode_errors == 1


def test_drain_until_handles_side_messages_as_they_come_and_leaves_the_primary(pair: Pair) -> None:
    cache: dict[int, float] = {}
    inbox = pair.service.inbox(TimeStatus)
    primary = inbox.primary(f"{PREFIX}/primary")
    inbox.side(f"{PREFIX}/a", VehicleSpeed, lambda r: cache.__setitem__(r.msg.seq, time.monotonic()))
    pair.routed()
    pub_p = pair.tool.publisher(f"{PREFIX}/primary", TimeStatus)
    pub_a = pair.tool.publisher(f"{PREFIX}/a", VehicleSpeed)
    pub_p.put(status(1))
    assert wait_for(lambda: primary.pending() == 1, 10)
    t0 = time.monotonic()
    assert not inbox.drain_until(lambda: 42 in cache, 0.2)  # a buffered primary neither ends nor spins the wait
    assert 0.2 <= time.monotonic() - t0 < 2.0

    def publish() -> None:
        time.sleep(0.2)
        pub_a.put(speed(41))
        pub_a.put(speed(42))

    t = threading.Thread(target=publish)
    t.start()
    assert inbox.drain_until(lambda: 42 in cache, 10.0)
    t.join()
    assert sorted(cache) == [41, 42] and time.monotonic() - cache[42] < 5.0
    assert primary.pending() == 1
    got = inbox.next(timeout=0)
    assert got is not None and got.msg.seq == 1
