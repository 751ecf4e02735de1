"""The bulk slcan reader (drivers/can_slcan.py) against the fake adapter on a real pty."""

from __future__ import annotations

import contextlib
import random
import threading
from pathlib import Path

import can
import pytest

from drivers.can_slcan import BulkSlcanBus
from tools.slcan_adapter import FakeSlcanAdapter, frame_line

pytestmark = pytest.mark.timeout(60)


def open_reader(adapter: FakeSlcanAdapter, **kwargs: object) -> BulkSlcanBus:
    bus = BulkSlcanBus(str(adapter.link), bitrate=500_000, sleep_after_open=0, listen_only=True, **kwargs)
    assert adapter.wait_open(5)
    return bus


def write_behind(adapter: FakeSlcanAdapter, data: bytes) -> threading.Thread:
    """Write to the host in a thread (the pty holds a few KiB; the reader must run meanwhile)."""
    writer = threading.Thread(target=adapter.pty.write, args=(data, 30.0), daemon=True)
    writer.start()
    return writer


def receive_all(bus: can.BusABC, timeout: float = 1.0) -> list[can.Message]:
    out = []
    while (msg := bus.recv(timeout)) is not None:
        out.append(msg)
    return out


def same_frame(a: can.Message, b: can.Message) -> bool:
    return (a.arbitration_id, a.is_extended_id, a.is_remote_frame, a.dlc, bytes(a.data)) == (
        b.arbitration_id,
        b.is_extended_id,
        b.is_remote_frame,
        b.dlc,
        bytes(b.data),
    )


def mixed_frames(n: int) -> list[can.Message]:
    rng = random.Random(3)
    out = []
    for i in range(n):
        kind = i % 4
        if kind == 0:
            out.append(can.Message(arbitration_id=rng.randrange(0x800), is_extended_id=False, data=rng.randbytes(8)))
        elif kind == 1:
            size = rng.randrange(9)
            out.append(
                can.Message(arbitration_id=rng.randrange(1 << 29), is_extended_id=True, data=rng.randbytes(size))
            )
        elif kind == 2:
            out.append(can.Message(arbitration_id=0xB4, is_extended_id=False, data=rng.randbytes(8)))
        else:
            out.append(can.Message(arbitration_id=0x123, is_extended_id=False, is_remote_frame=True, dlc=4))
    return out


def test_without_filters_every_frame_arrives_as_python_can_reads_it(tmp_path: Path) -> None:
    frames = mixed_frames(4000)
    with FakeSlcanAdapter(tmp_path / "can") as adapter:
        bus = open_reader(adapter)
        try:
            writer = write_behind(adapter, b"".join(frame_line(m) for m in frames))
            got = receive_all(bus)
            writer.join(5)
        finally:
            bus.shutdown()
    assert len(got) == len(frames)
    assert all(same_frame(g, f) for g, f in zip(got, frames, strict=True))
    assert bus.filtered == 0 and bus.malformed == 0
    assert all(g.timestamp > 0 for g in got)
    assert "L" in adapter.commands and "O" not in adapter.commands  # python-can's open, listen-only


def test_can_filters_drop_other_ids_before_they_are_built_and_count_them(tmp_path: Path) -> None:
    frames = mixed_frames(4000)
    filters = [
        {"can_id": 0xB4, "can_mask": 0x7FF, "extended": False},
        {"can_id": 0x00FEF100, "can_mask": 0x03FFFF00, "extended": True},
    ]
    ccvs1 = [can.Message(arbitration_id=(p << 26) | 0xFEF100 | p, is_extended_id=True, data=bytes(8)) for p in range(8)]
    with FakeSlcanAdapter(tmp_path / "can") as adapter:
        bus = open_reader(adapter, can_filters=filters)
        try:
            writer = write_behind(adapter, b"".join(frame_line(m) for m in frames + ccvs1))
            got = receive_all(bus)
            writer.join(5)
        finally:
            bus.shutdown()
    wanted = [m for m in frames if m.arbitration_id == 0xB4 and not m.is_extended_id] + ccvs1
    assert len(got) == len(wanted) and all(same_frame(g, w) for g, w in zip(got, wanted, strict=True))
    assert bus.filtered == len(frames) + len(ccvs1) - len(wanted)


def test_malformed_lines_fd_frames_and_replies_are_told_apart(tmp_path: Path) -> None:
    good = can.Message(arbitration_id=0x24, is_extended_id=False, data=bytes(range(8)))
    lines = [
        b"tXYZ8" + b"00" * 8,  # not a hex id
        b"t1238001122",  # eight bytes announced, three given
        b"z",  # a transmit reply
        b"V1013",  # a version reply
        b"d1239" + bytes(range(12)).hex().upper().encode(),  # CAN FD, DLC 9 = 12 bytes
        b"B12345678A" + bytes(range(16)).hex().upper().encode(),  # FD extended, bitrate switch, DLC A = 16 bytes
        b"\a",  # an error reply
    ]
    with FakeSlcanAdapter(tmp_path / "can") as adapter:
        bus = open_reader(adapter)
        try:
            writer = write_behind(adapter, b"\r".join(lines) + b"\r" + frame_line(good))
            got = receive_all(bus)
            writer.join(5)
            assert bus.malformed == 2 and "t1238001122" in bus.last_malformed and "3 data bytes" in bus.last_malformed
            writer = write_behind(adapter, b"garbage" * 100 + b"\r" + frame_line(good))  # not slcan at all
            after = receive_all(bus)
            writer.join(5)
        finally:
            bus.shutdown()
    fd, fd_ext, last = got
    assert fd.is_fd and not fd.bitrate_switch and fd.dlc == 12 and bytes(fd.data) == bytes(range(12))
    assert fd_ext.is_fd and fd_ext.bitrate_switch and fd_ext.is_extended_id and fd_ext.arbitration_id == 0x12345678
    assert bytes(fd_ext.data) == bytes(range(16))
    assert same_frame(last, good)
    # 700 characters in one line or in two reads: counted (once or twice), and the frame after them arrives
    assert bus.malformed in (3, 4) and "characters" in bus.last_malformed
    assert len(after) == 1 and same_frame(after[0], good)


def test_a_stream_of_filtered_frames_does_not_hold_recv_past_its_timeout(tmp_path: Path) -> None:
    """Frames keep coming, none passes: recv must still return at its timeout (the driver's loop depends on it);
    a reader that looped until the stream paused would hang here until the test's timeout."""
    noise = b"".join(
        frame_line(can.Message(arbitration_id=0x300, is_extended_id=False, data=bytes(8))) for _ in range(200)
    )
    stop = threading.Event()
    with FakeSlcanAdapter(tmp_path / "can") as adapter:
        bus = open_reader(adapter, can_filters=[{"can_id": 0xB4, "can_mask": 0x7FF, "extended": False}])

        def flood() -> None:
            while not stop.is_set():
                adapter.pty.write(noise, timeout=30)

        feeder = threading.Thread(target=flood, daemon=True)
        feeder.start()
        try:
            assert bus.recv(timeout=0.2) is None
            assert feeder.is_alive()  # the stream had not stopped when recv returned
            assert bus.filtered > 0
        finally:
            stop.set()
            feeder.join(5)
            bus.shutdown()


def test_an_unplugged_adapter_is_a_can_error(tmp_path: Path) -> None:
    adapter = FakeSlcanAdapter(tmp_path / "can")
    bus = open_reader(adapter)
    try:
        adapter.close()
        with pytest.raises(can.CanError, match="Could not read from serial device"):
            for _ in range(50):
                bus.recv(timeout=0.1)
    finally:
        with contextlib.suppress(can.CanError):  # closing says C to an adapter that is gone
            bus.shutdown()
