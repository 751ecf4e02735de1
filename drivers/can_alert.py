"""An Alert as the CAN frame of the project's alert DBC (edge/data/dbc/pothole_alert.dbc, docs/can.md).

"car": standard id 0x5F0 (POTHOLE_ALERT_CAR). "j1939": Proprietary B PGN 65440 (0xFFA0), priority 6, from
the configured source address (POTHOLE_ALERT_J1939). Both carry the same 8 bytes, little-endian:
AlertKind (new/known), Severity (unknown/low/moderate/high), DistanceAhead (0.1 m), TimeToReach (0.01 s,
0xFFFF when unknown), LateralOffset (1 mm, left positive), Counter (the Alert's seq & 0xFF).
"""

from __future__ import annotations

from typing import Literal

import can
from cantools.database.can import Message as DbcMessage

from drivers.can_decode import load_dbc
from edge.messages import Alert

ALERT_DBC = "builtin:pothole_alert"
FRAME_NAMES = {"car": "POTHOLE_ALERT_CAR", "j1939": "POTHOLE_ALERT_J1939"}

# the tracker's and the pipelines' severity words onto the frame's four levels
SEVERITY_LEVELS = {
    "low": "low",
    "minor": "low",
    "l": "low",
    "moderate": "moderate",
    "medium": "moderate",
    "m": "moderate",
    "high": "high",
    "severe": "high",
    "h": "high",
}


def _clip(value: float, sig_min: float | None, sig_max: float | None) -> float:
    lo = sig_min if sig_min is not None else value
    hi = sig_max if sig_max is not None else value
    return min(max(value, lo), hi)


class AlertEncoder:
    """Encodes Alerts as frames of one kind ("car" or "j1939") with cantools."""

    def __init__(self, frame: Literal["car", "j1939"], j1939_source_address: int | None = None) -> None:
        self.db = load_dbc(ALERT_DBC)
        self.message: DbcMessage = self.db.get_message_by_name(FRAME_NAMES[frame])
        self.frame = frame
        if frame == "j1939":
            if j1939_source_address is None or not 0 <= j1939_source_address <= 253:
                raise ValueError(f"j1939 alert frames need a source address in 0..253, got {j1939_source_address}")
            self.arbitration_id = (self.message.frame_id & ~0xFF) | j1939_source_address
        else:
            self.arbitration_id = self.message.frame_id

    def values(self, alert: Alert) -> dict[str, float | str]:
        """The signal values of ``alert`` (numbers clipped to each signal's range)."""
        sig = self.message.get_signal_by_name

        def clipped(name: str, value: float) -> float:
            s = sig(name)
            return _clip(value, s.minimum, s.maximum)

        ttr: float | str = "NotAvailable"
        if alert.time_to_reach_s is not None:
            ttr = clipped("TimeToReach", alert.time_to_reach_s)
        return {
            "AlertKind": alert.kind,
            "Severity": SEVERITY_LEVELS.get(alert.severity.strip().lower(), "unknown"),
            "DistanceAhead": clipped("DistanceAhead", alert.distance_m),
            "TimeToReach": ttr,
            "LateralOffset": clipped("LateralOffset", alert.lateral_offset_m),
            "Counter": alert.seq & 0xFF,
        }

    def encode(self, alert: Alert) -> can.Message:
        data = self.message.encode(self.values(alert))
        return can.Message(
            arbitration_id=self.arbitration_id,
            is_extended_id=self.message.is_extended_frame,
            data=data,
        )
