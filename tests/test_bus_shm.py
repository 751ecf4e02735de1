"""Shared memory on the bus (edge/bus.py): the pool is made on the first large payload, and a latest-wins
payload never waits for a full pool (it is sent as a copy)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import zenoh
from harness import make_config, tool_bus


def _shm_config(tmp_path: Path, pool_bytes: int) -> Path:
    def patch(t: dict[str, Any]) -> None:
        t["bus"]["shared_memory"] = True
        t["bus"]["shm_pool_bytes"] = pool_bytes

    return make_config(tmp_path, patch)


def test_the_pool_is_made_on_the_first_large_payload(tmp_path: Path) -> None:
    with tool_bus(_shm_config(tmp_path, 1 << 20)) as bus:
        assert bus.shared_memory and bus._shm is None
        assert bus.payload(b"x" * 100) == b"x" * 100  # small: as it is, no pool
        assert bus._shm is None
        big = bus.payload(b"y" * 100_000)
        assert isinstance(big, zenoh.ZBytes) and bus._shm is not None
        assert big.to_bytes() == b"y" * 100_000


def test_a_latest_wins_payload_is_copied_when_the_pool_is_full(tmp_path: Path) -> None:
    with tool_bus(_shm_config(tmp_path, 256 * 1024)) as bus:
        held = [bus.payload(b"a" * 200_000)]  # most of the pool, still referenced (a peer has not let go)
        assert isinstance(held[0], zenoh.ZBytes)
        second = bus.payload(b"b" * 200_000, block=False)  # must not wait for the first to come back
        assert second == b"b" * 200_000
