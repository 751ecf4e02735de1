"""A minimal OGC GeoPackage (1.3) writer on the standard library's sqlite3: the required metadata tables
(gpkg_spatial_ref_sys, gpkg_contents, gpkg_geometry_columns), feature tables, and geometries as GeoPackage
binary (the "GP" header, then little-endian WKB). Everything here is EPSG:4326 (x = longitude,
y = latitude), two dimensions.
"""

from __future__ import annotations

import sqlite3
import struct
from collections.abc import Sequence

APPLICATION_ID = 0x47504B47  # "GPKG"
USER_VERSION = 10300  # GeoPackage 1.3 (GDAL 3.6 warns on 1.4 files; the tables are the same)
SRS_ID = 4326

WGS84_WKT = (
    'GEOGCS["WGS 84",DATUM["WGS_1984",SPHEROID["WGS 84",6378137,298.257223563,AUTHORITY["EPSG","7030"]],'
    'AUTHORITY["EPSG","6326"]],PRIMEM["Greenwich",0,AUTHORITY["EPSG","8901"]],UNIT["degree",0.0174532925199433,'
    'AUTHORITY["EPSG","9122"]],AXIS["Latitude",NORTH],AXIS["Longitude",EAST],AUTHORITY["EPSG","4326"]]'
)

SQL_TYPES = {
    "int": "INTEGER",
    "float": "DOUBLE",
    "text": "TEXT",
    "datetime": "DATETIME",
    "bool": "BOOLEAN",
    "blob": "BLOB",
}

_WKB_POINT = 1
_WKB_LINESTRING = 2


def gp_point(lon: float, lat: float, srs_id: int = SRS_ID) -> bytes:
    """GeoPackage binary of a 2D point: header without envelope (flags: little-endian), then WKB."""
    return b"GP" + struct.pack("<BBi", 0, 0x01, srs_id) + struct.pack("<BIdd", 1, _WKB_POINT, lon, lat)


def gp_linestring(coords: Sequence[tuple[float, float]], srs_id: int = SRS_ID) -> bytes:
    """GeoPackage binary of a 2D line string with its [minx, maxx, miny, maxy] envelope."""
    xs = [c[0] for c in coords]
    ys = [c[1] for c in coords]
    flags = 0x01 | (1 << 1)  # little-endian, envelope type 1 (xy)
    header = b"GP" + struct.pack("<BBi", 0, flags, srs_id) + struct.pack("<4d", min(xs), max(xs), min(ys), max(ys))
    wkb = struct.pack("<BII", 1, _WKB_LINESTRING, len(coords)) + b"".join(struct.pack("<dd", x, y) for x, y in coords)
    return header + wkb


def parse_gp_point(blob: bytes) -> tuple[float, float]:
    """(lon, lat) of a point written by :func:`gp_point` (for tests and read-back checks)."""
    if blob[:2] != b"GP":
        raise ValueError("not a GeoPackage geometry blob")
    flags = blob[3]
    env = (flags >> 1) & 0x07
    offset = 8 + {0: 0, 1: 32, 2: 48, 3: 48, 4: 64}[env]
    order = "<" if blob[offset] == 1 else ">"
    _typ, x, y = struct.unpack(order + "Idd", blob[offset + 1 : offset + 21])
    return float(x), float(y)


def is_geopackage(conn: sqlite3.Connection) -> bool:
    row = conn.execute("SELECT count(*) FROM sqlite_master WHERE type = 'table' AND name = 'gpkg_contents'").fetchone()
    return bool(row[0])


def has_tables(conn: sqlite3.Connection) -> bool:
    return bool(conn.execute("SELECT count(*) FROM sqlite_master WHERE type = 'table'").fetchone()[0])


def create_core(conn: sqlite3.Connection) -> None:
    """The mandatory GeoPackage tables and SRS rows (in the caller's transaction)."""
    conn.execute(f"PRAGMA application_id = {APPLICATION_ID}")
    conn.execute(f"PRAGMA user_version = {USER_VERSION}")
    conn.execute(
        "CREATE TABLE gpkg_spatial_ref_sys (srs_name TEXT NOT NULL, srs_id INTEGER NOT NULL PRIMARY KEY, "
        "organization TEXT NOT NULL, organization_coordsys_id INTEGER NOT NULL, definition TEXT NOT NULL, "
        "description TEXT)"
    )
    conn.executemany(
        "INSERT INTO gpkg_spatial_ref_sys VALUES (?, ?, ?, ?, ?, ?)",
        [
            ("WGS 84 geodetic", 4326, "EPSG", 4326, WGS84_WKT, "longitude/latitude coordinates in decimal degrees"),
            ("Undefined cartesian SRS", -1, "NONE", -1, "undefined", "undefined cartesian coordinate reference system"),
            ("Undefined geographic SRS", 0, "NONE", 0, "undefined", "undefined geographic coordinate reference system"),
        ],
    )
    conn.execute(
        "CREATE TABLE gpkg_contents (table_name TEXT NOT NULL PRIMARY KEY, data_type TEXT NOT NULL, "
        "identifier TEXT UNIQUE, description TEXT DEFAULT '', last_change DATETIME NOT NULL DEFAULT "
        "(strftime('%Y-%m-%dT%H:%M:%fZ','now')), min_x DOUBLE, min_y DOUBLE, max_x DOUBLE, max_y DOUBLE, "
        "srs_id INTEGER, CONSTRAINT fk_gc_r_srs_id FOREIGN KEY (srs_id) REFERENCES gpkg_spatial_ref_sys(srs_id))"
    )
    conn.execute(
        "CREATE TABLE gpkg_geometry_columns (table_name TEXT NOT NULL, column_name TEXT NOT NULL, "
        "geometry_type_name TEXT NOT NULL, srs_id INTEGER NOT NULL, z TINYINT NOT NULL, m TINYINT NOT NULL, "
        "CONSTRAINT pk_geom_cols PRIMARY KEY (table_name, column_name), CONSTRAINT uk_gc_table_name UNIQUE "
        "(table_name), CONSTRAINT fk_gc_tn FOREIGN KEY (table_name) REFERENCES gpkg_contents(table_name), "
        "CONSTRAINT fk_gc_srs FOREIGN KEY (srs_id) REFERENCES gpkg_spatial_ref_sys (srs_id))"
    )


def create_feature_table(
    conn: sqlite3.Connection,
    table: str,
    geometry_type: str,
    columns: dict[str, str],
    *,
    unique: Sequence[str],
    description: str,
) -> None:
    """A feature table (fid, geom, then the typed columns) registered in gpkg_contents/geometry_columns."""
    cols = ", ".join(f'"{c}" {SQL_TYPES[t]}' for c, t in columns.items())
    uniq = ", ".join(f'"{c}"' for c in unique)
    conn.execute(
        f'CREATE TABLE "{table}" (fid INTEGER PRIMARY KEY AUTOINCREMENT NOT NULL, geom {geometry_type}, {cols}, '
        f"UNIQUE ({uniq}))"
    )
    conn.execute(
        "INSERT INTO gpkg_contents (table_name, data_type, identifier, description, srs_id) VALUES (?, 'features', "
        "?, ?, ?)",
        (table, table, description, SRS_ID),
    )
    conn.execute("INSERT INTO gpkg_geometry_columns VALUES (?, 'geom', ?, ?, 0, 0)", (table, geometry_type, SRS_ID))


def touch_contents(conn: sqlite3.Connection, table: str, bbox: tuple[float, float, float, float] | None) -> None:
    """Record a change (and widen the layer's bounding box to include bbox = (min_x, min_y, max_x, max_y))."""
    conn.execute(
        "UPDATE gpkg_contents SET last_change = strftime('%Y-%m-%dT%H:%M:%fZ','now') WHERE table_name = ?", (table,)
    )
    if bbox is None:
        return
    conn.execute(
        "UPDATE gpkg_contents SET min_x = min(coalesce(min_x, :a), :a), min_y = min(coalesce(min_y, :b), :b), "
        "max_x = max(coalesce(max_x, :c), :c), max_y = max(coalesce(max_y, :d), :d) WHERE table_name = :t",
        {"a": bbox[0], "b": bbox[1], "c": bbox[2], "d": bbox[3], "t": table},
    )
