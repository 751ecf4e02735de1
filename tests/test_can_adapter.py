"""The fake slcan adapter against python-can's real slcan interface on a pseudo-terminal."""

from __future__ import annotations

import contextlib
from pathlib import Path

import can
import pytest
from harness import wait_for

from tools.slcan_adapter import FakeSlcanAdapter


def open_host(adapter: FakeSlcanAdapter, listen_only: bool) -> can.BusABC:
    return can.Bus(
        interface="slcan", channel=str(adapter.link), bitrate=250_000, sleep_after_open=0, listen_only=listen_only
    )


def test_listen_only_host_gets_frames_and_cannot_send(tmp_path: Path) -> None:
    with FakeSlcanAdapter(tmp_path / "can") as adapter:
        assert (tmp_path / "can").is_symlink()
        host = open_host(adapter, listen_only=True)
        try:
            assert adapter.wait_open(2)
            assert wait_for(lambda: adapter.mode == "listen_only", 2)
            assert adapter.bitrate == 250_000
            assert "L" in adapter.commands and "O" not in adapter.commands
            frames = [
                can.Message(arbitration_id=0xB4, is_extended_id=False, data=bytes.fromhex("00000000000E10DA")),
                can.Message(arbitration_id=0x18FEF100, is_extended_id=True, data=bytes(range(8))),
                can.Message(arbitration_id=0x123, is_extended_id=False, is_remote_frame=True, dlc=2),
                can.Message(arbitration_id=0x1ABCDE, is_extended_id=True, is_remote_frame=True, dlc=0),
            ]
            for f in frames:
                assert adapter.inject(f)
            got = [host.recv(2) for _ in frames]
            for want, have in zip(frames, got, strict=True):
                assert have is not None
                assert have.arbitration_id == want.arbitration_id
                assert have.is_extended_id == want.is_extended_id
                assert have.is_remote_frame == want.is_remote_frame
                assert bytes(have.data) == bytes(want.data) or want.is_remote_frame
            host.send(can.Message(arbitration_id=0x5F0, is_extended_id=False, data=b"\x01"))
            assert wait_for(lambda: len(adapter.refused) == 1, 2)
            assert adapter.sent == []
            assert host.get_version(2) == (10, 13)
            assert host.get_serial_number(2) == "PE01"
        finally:
            host.shutdown()
        assert wait_for(lambda: adapter.mode == "closed", 2)
    assert not (tmp_path / "can").exists()


def test_normal_host_sends_are_recorded(tmp_path: Path) -> None:
    with FakeSlcanAdapter(tmp_path / "can") as adapter:
        host = open_host(adapter, listen_only=False)
        try:
            assert wait_for(lambda: adapter.mode == "normal", 2)
            host.send(can.Message(arbitration_id=0x5F0, is_extended_id=False, data=bytes.fromhex("0dd204ffff0cfe07")))
            host.send(can.Message(arbitration_id=0x18FFA02A, is_extended_id=True, data=b"\x01\x02"))
            assert adapter.wait_sent(2, 2)
            a, b = adapter.sent
            alert = bytes.fromhex("0dd204ffff0cfe07")
            assert (a.arbitration_id, a.is_extended_id, bytes(a.data)) == (0x5F0, False, alert)
            assert (b.arbitration_id, b.is_extended_id, bytes(b.data)) == (0x18FFA02A, True, b"\x01\x02")
            assert adapter.refused == []
        finally:
            host.shutdown()


def test_no_frames_reach_a_closed_channel_and_unplugging_fails_host_reads(tmp_path: Path) -> None:
    adapter = FakeSlcanAdapter(tmp_path / "can")
    assert not adapter.inject(can.Message(arbitration_id=1, is_extended_id=False, data=b""))
    host = open_host(adapter, listen_only=True)
    try:
        assert adapter.wait_open(2)
        adapter.close()
        with pytest.raises(can.CanError):
            for _ in range(50):
                host.recv(0.05)
    finally:
        with contextlib.suppress(can.CanError):
            host.shutdown()
