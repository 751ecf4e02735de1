"""WGS84 <-> local ENU about a fixed origin (exact ECEF transform, fine for the tens of km of a drive)."""

from __future__ import annotations

import math

A = 6_378_137.0
F = 1 / 298.257223563
E2 = F * (2 - F)


def _ecef(lat_deg: float, lon_deg: float, h: float) -> tuple[float, float, float]:
    lat, lon = math.radians(lat_deg), math.radians(lon_deg)
    n = A / math.sqrt(1 - E2 * math.sin(lat) ** 2)
    return (
        (n + h) * math.cos(lat) * math.cos(lon),
        (n + h) * math.cos(lat) * math.sin(lon),
        (n * (1 - E2) + h) * math.sin(lat),
    )


class LocalFrame:
    """East-north-up metres about (lat0, lon0, h0)."""

    def __init__(self, lat0_deg: float, lon0_deg: float, h0_m: float = 0.0) -> None:
        self.lat0, self.lon0, self.h0 = lat0_deg, lon0_deg, h0_m
        self._o = _ecef(lat0_deg, lon0_deg, h0_m)
        la, lo = math.radians(lat0_deg), math.radians(lon0_deg)
        self._sl, self._cl, self._so, self._co = math.sin(la), math.cos(la), math.sin(lo), math.cos(lo)

    def to_enu(self, lat_deg: float, lon_deg: float, h_m: float | None = None) -> tuple[float, float, float]:
        x, y, z = _ecef(lat_deg, lon_deg, self.h0 if h_m is None else h_m)
        dx, dy, dz = x - self._o[0], y - self._o[1], z - self._o[2]
        e = -self._so * dx + self._co * dy
        n = -self._sl * self._co * dx - self._sl * self._so * dy + self._cl * dz
        u = self._cl * self._co * dx + self._cl * self._so * dy + self._sl * dz
        return e, n, u

    def to_wgs84(self, e: float, n: float, u: float = 0.0) -> tuple[float, float, float]:
        dx = -self._so * e - self._sl * self._co * n + self._cl * self._co * u
        dy = self._co * e - self._sl * self._so * n + self._cl * self._so * u
        dz = self._cl * n + self._sl * u
        x, y, z = self._o[0] + dx, self._o[1] + dy, self._o[2] + dz
        lon = math.atan2(y, x)
        p = math.hypot(x, y)
        lat = math.atan2(z, p * (1 - E2))
        for _ in range(5):
            nn = A / math.sqrt(1 - E2 * math.sin(lat) ** 2)
            h = p / math.cos(lat) - nn
            lat = math.atan2(z, p * (1 - E2 * nn / (nn + h)))
        nn = A / math.sqrt(1 - E2 * math.sin(lat) ** 2)
        h = p / math.cos(lat) - nn
        return math.degrees(lat), math.degrees(lon), h
