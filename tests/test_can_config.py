"""The CAN config cross-checks `pothole config check` reports."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
from harness import make_config

from edge.config import ConfigError


def problems(tmp_path: Path, **can: Any) -> list[str]:
    def patch(raw: dict[str, Any]) -> None:
        raw["can"]["vehicle"].update(can)

    with pytest.raises(ConfigError) as err:
        make_config(tmp_path, patch)
    return [p.key for p in err.value.problems]


def test_j1939_needs_source_addresses(tmp_path: Path) -> None:
    assert problems(tmp_path, protocol="j1939", dbc="builtin:j1939") == ["can.vehicle.j1939_source_address"]
    assert problems(tmp_path, protocol="j1939", j1939_source_address=254) == ["can.vehicle.j1939_source_address"]
    display = {"interface": "slcan", "channel": "/dev/ttyACM1", "bitrate": 250000, "frame": "j1939"}
    assert problems(tmp_path, transmit=display) == ["can.vehicle.transmit.j1939_source_address"]


def test_alerts_cannot_go_out_on_the_bus_that_is_read(tmp_path: Path) -> None:
    def patch(raw: dict[str, Any]) -> None:
        c = raw["can"]["vehicle"]
        c["transmit"] = {"interface": c["interface"], "channel": c["channel"], "bitrate": 500000, "frame": "car"}

    with pytest.raises(ConfigError) as err:
        make_config(tmp_path, patch)
    assert [p.key for p in err.value.problems] == ["can.vehicle.transmit.channel"]
