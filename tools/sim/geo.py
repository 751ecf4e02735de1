"""Local ENU metres <-> WGS84 lat/lon around an anchor (a tangent plane; exact enough over a few km)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

_A = 6378137.0  # WGS84 semi-major axis
_E2 = 6.69437999014e-3  # first eccentricity squared


@dataclass(frozen=True)
class Anchor:
    """The origin of the local east-north-up frame."""

    lat_deg: float
    lon_deg: float
    alt_m: float = 150.0

    @property
    def _radii(self) -> tuple[float, float]:
        """(metres per radian of latitude, metres per radian of longitude) at the anchor."""
        s = math.sin(math.radians(self.lat_deg))
        w = math.sqrt(1.0 - _E2 * s * s)
        meridian = _A * (1.0 - _E2) / w**3
        normal = _A / w
        return meridian, normal * math.cos(math.radians(self.lat_deg))

    def to_latlon(self, east_m: np.ndarray | float, north_m: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        rn, re = self._radii
        lat = self.lat_deg + np.degrees(np.asarray(north_m, dtype=np.float64) / rn)
        lon = self.lon_deg + np.degrees(np.asarray(east_m, dtype=np.float64) / re)
        return lat, lon

    def to_enu(self, lat_deg: np.ndarray | float, lon_deg: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        rn, re = self._radii
        north = np.radians(np.asarray(lat_deg, dtype=np.float64) - self.lat_deg) * rn
        east = np.radians(np.asarray(lon_deg, dtype=np.float64) - self.lon_deg) * re
        return east, north


def distance_m(lat1: float, lon1: float, lat2: float, lon2: float) -> float:
    """Ground distance between two nearby points (local tangent plane at the first)."""
    e, n = Anchor(lat1, lon1).to_enu(lat2, lon2)
    return float(math.hypot(float(e), float(n)))
