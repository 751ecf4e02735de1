"""Nearby look-ups of potholes: an R*Tree virtual table when this sqlite3 has one, else the lat/lon index.

The R*Tree ``potholes_rtree(id, min_lat, max_lat, min_lon, max_lon)`` mirrors each pothole's point
(id = the potholes rowid), kept in step by triggers in the same transaction as the record itself, and
rebuilt at open if it ever disagrees with the table. Either way a query first selects a lat/lon box
around the point and then keeps the rows within the radius (haversine).
"""

from __future__ import annotations

import math
import sqlite3

EARTH_RADIUS_M = 6_371_008.8

_RTREE_SQL = (
    "CREATE VIRTUAL TABLE IF NOT EXISTS potholes_rtree USING rtree(id, min_lat, max_lat, min_lon, max_lon)",
    """CREATE TRIGGER IF NOT EXISTS potholes_rtree_insert AFTER INSERT ON potholes BEGIN
         INSERT OR REPLACE INTO potholes_rtree VALUES (new.rowid, new.lat_deg, new.lat_deg, new.lon_deg, new.lon_deg);
       END""",
    """CREATE TRIGGER IF NOT EXISTS potholes_rtree_update AFTER UPDATE OF lat_deg, lon_deg ON potholes BEGIN
         INSERT OR REPLACE INTO potholes_rtree VALUES (new.rowid, new.lat_deg, new.lat_deg, new.lon_deg, new.lon_deg);
       END""",
    """CREATE TRIGGER IF NOT EXISTS potholes_rtree_delete AFTER DELETE ON potholes BEGIN
         DELETE FROM potholes_rtree WHERE id = old.rowid;
       END""",
)


def haversine_m(lat1: float, lon1: float, lat2: float, lon2: float) -> float:
    p1, p2 = math.radians(lat1), math.radians(lat2)
    dp, dl = p2 - p1, math.radians(lon2 - lon1)
    a = math.sin(dp / 2) ** 2 + math.cos(p1) * math.cos(p2) * math.sin(dl / 2) ** 2
    return 2 * EARTH_RADIUS_M * math.asin(min(1.0, math.sqrt(a)))


def bbox(lat: float, lon: float, radius_m: float) -> tuple[float, float, float, float]:
    """(min_lat, max_lat, min_lon, max_lon) of a box holding the circle."""
    dlat = math.degrees(radius_m / EARTH_RADIUS_M)
    coslat = max(1e-6, math.cos(math.radians(lat)))
    dlon = math.degrees(radius_m / (EARTH_RADIUS_M * coslat))
    return lat - dlat, lat + dlat, lon - dlon, lon + dlon


class SpatialIndex:
    """Nearby queries over the potholes table, by R*Tree or by the (lat_deg, lon_deg) B-tree index."""

    def __init__(self, conn: sqlite3.Connection, *, use_rtree: bool, writable: bool) -> None:
        self.conn = conn
        self.kind = "rtree" if use_rtree and (self._has_rtree() or writable) else "latlon"
        if self.kind == "rtree" and writable:
            self._ensure()

    def _has_rtree(self) -> bool:
        row = self.conn.execute("SELECT 1 FROM sqlite_master WHERE name = 'potholes_rtree'").fetchone()
        return row is not None

    def _ensure(self) -> None:
        self.conn.execute("BEGIN IMMEDIATE")
        try:
            for sql in _RTREE_SQL:
                self.conn.execute(sql)
            n_table = self.conn.execute("SELECT count(*) FROM potholes").fetchone()[0]
            n_tree = self.conn.execute("SELECT count(*) FROM potholes_rtree").fetchone()[0]
            if n_table != n_tree:
                self.conn.execute("DELETE FROM potholes_rtree")
                self.conn.execute(
                    "INSERT INTO potholes_rtree SELECT rowid, lat_deg, lat_deg, lon_deg, lon_deg FROM potholes"
                )
            self.conn.execute("COMMIT")
        except BaseException:
            self.conn.execute("ROLLBACK")
            raise

    def candidate_uuids(self, lat: float, lon: float, radius_m: float) -> list[tuple[str, float, float]]:
        """(uuid, lat, lon) of the potholes within ``radius_m`` of the point, nearest first."""
        lo_lat, hi_lat, lo_lon, hi_lon = bbox(lat, lon, radius_m)
        if self.kind == "rtree":
            rows = self.conn.execute(
                "SELECT p.uuid, p.lat_deg, p.lon_deg FROM potholes_rtree r JOIN potholes p ON p.rowid = r.id "
                "WHERE r.max_lat >= ? AND r.min_lat <= ? AND r.max_lon >= ? AND r.min_lon <= ?",
                (lo_lat, hi_lat, lo_lon, hi_lon),
            ).fetchall()
        else:
            rows = self.conn.execute(
                "SELECT uuid, lat_deg, lon_deg FROM potholes WHERE lat_deg BETWEEN ? AND ? AND lon_deg BETWEEN ? AND ?",
                (lo_lat, hi_lat, lo_lon, hi_lon),
            ).fetchall()
        near = [(str(u), float(la), float(lo)) for u, la, lo in rows if haversine_m(lat, lon, la, lo) <= radius_m]
        near.sort(key=lambda r: haversine_m(lat, lon, r[1], r[2]))
        return near
