"""The agency database's schema (PostGIS) and its migrations.

Tables are created unqualified, i.e. in the first schema of the connection's search_path (choose one with
``options=-csearch_path%3Droads,public`` in the URL; PostGIS must be reachable on that path).
``pothole_sync_schema`` holds the version. All migration steps run in ONE transaction under a
transaction-level advisory lock, so two syncs starting together do not race and a sync killed mid-way leaves
the previous version intact; a database newer than this software is refused.
"""

from __future__ import annotations

import psycopg

SCHEMA_VERSION = 1

# pg_advisory_xact_lock keys ("pothole" in ASCII, + 1 / + 2)
MIGRATE_LOCK = 0x706F74686F6C65 + 1
MERGE_LOCK = 0x706F74686F6C65 + 2


class SchemaError(RuntimeError):
    """PostGIS is missing and cannot be created, or the database schema is newer than this software."""


_V1 = [
    """CREATE TABLE pothole (
        id bigserial PRIMARY KEY,
        geom geometry(Point, 4326) NOT NULL,
        position_sigma_m double precision,
        report_uuids uuid[] NOT NULL DEFAULT '{}',
        vehicles text[] NOT NULL DEFAULT '{}',
        report_count integer NOT NULL DEFAULT 0,
        freshest_report uuid,
        status text,
        depth_max_m double precision,
        depth_mean_m double precision,
        area_m2 double precision,
        volume_m3 double precision,
        length_m double precision,
        width_m double precision,
        severity_fhwa text,
        severity_astm text,
        score double precision,
        observations integer,
        first_seen_ns bigint,
        last_seen_ns bigint,
        first_seen timestamptz,
        last_seen timestamptz,
        created_at timestamptz NOT NULL DEFAULT now(),
        updated_at timestamptz NOT NULL DEFAULT now()
    )""",
    "CREATE INDEX pothole_geog_idx ON pothole USING gist ((geom::geography))",
    "CREATE INDEX pothole_geom_idx ON pothole USING gist (geom)",
    "CREATE INDEX pothole_report_uuids_idx ON pothole USING gin (report_uuids)",
    """CREATE TABLE pothole_report (
        uuid uuid PRIMARY KEY,
        vehicle text NOT NULL,
        revision integer NOT NULL,
        geom geometry(Point, 4326) NOT NULL,
        position_sigma_m double precision,
        depth_max_m double precision,
        depth_mean_m double precision,
        area_m2 double precision,
        volume_m3 double precision,
        length_m double precision,
        width_m double precision,
        severity_fhwa text,
        severity_astm text,
        score double precision,
        status text NOT NULL,
        observations integer,
        passes_seen integer,
        passes_not_seen integer,
        not_seen_streak integer,
        first_seen_ns bigint,
        last_seen_ns bigint,
        first_seen timestamptz,
        last_seen timestamptz,
        created_ns bigint,
        updated_ns bigint,
        drive_id text,
        pipelines text[],
        outline_enu_m jsonb,
        provenance jsonb,
        evidence_jpeg bytea,
        pothole_id bigint REFERENCES pothole (id),
        updated_at timestamptz NOT NULL DEFAULT now()
    )""",
    "CREATE INDEX pothole_report_pothole_idx ON pothole_report (pothole_id)",
    "CREATE INDEX pothole_report_geom_idx ON pothole_report USING gist (geom)",
    "CREATE INDEX pothole_report_geog_idx ON pothole_report USING gist ((geom::geography))",
    "CREATE INDEX pothole_report_vehicle_idx ON pothole_report (vehicle)",
    """CREATE TABLE drive_track (
        vehicle text NOT NULL,
        drive_id text NOT NULL,
        track_id bigint NOT NULL,
        start_ns bigint NOT NULL,
        end_ns bigint NOT NULL,
        start_time timestamptz,
        end_time timestamptz,
        half_width_m double precision,
        times_ns bigint[],
        geom geometry(LineString, 4326) NOT NULL,
        updated_at timestamptz NOT NULL DEFAULT now(),
        PRIMARY KEY (vehicle, drive_id, track_id)
    )""",
    "CREATE INDEX drive_track_geom_idx ON drive_track USING gist (geom)",
]

MIGRATIONS: dict[int, list[str]] = {1: _V1}


def _ensure_postgis(cur: psycopg.Cursor[tuple[object, ...]]) -> None:
    cur.execute("SELECT extversion FROM pg_extension WHERE extname = 'postgis'")
    if cur.fetchone() is not None:
        return
    cur.execute("SAVEPOINT postgis")
    try:
        cur.execute("CREATE EXTENSION postgis")
    except psycopg.Error as exc:
        cur.execute("ROLLBACK TO SAVEPOINT postgis")
        raise SchemaError(
            "the PostGIS extension is not installed in this database and this role cannot create it "
            f"({exc.diag.message_primary or exc}); a database owner must run CREATE EXTENSION postgis"
        ) from exc
    cur.execute("RELEASE SAVEPOINT postgis")


def migrate(conn: psycopg.Connection[tuple[object, ...]]) -> tuple[int, int]:
    """Bring the schema to SCHEMA_VERSION in one transaction; (version found, version now)."""
    with conn.transaction(), conn.cursor() as cur:
        cur.execute("SELECT pg_advisory_xact_lock(%s)", (MIGRATE_LOCK,))
        _ensure_postgis(cur)
        cur.execute("SELECT to_regclass('pothole_sync_schema')")
        row = cur.fetchone()
        if row is None or row[0] is None:
            cur.execute("CREATE TABLE pothole_sync_schema (version integer NOT NULL)")
            cur.execute("INSERT INTO pothole_sync_schema VALUES (0)")
        cur.execute("SELECT version FROM pothole_sync_schema")
        found_row = cur.fetchone()
        found = int(found_row[0]) if found_row else 0  # type: ignore[call-overload]
        if found > SCHEMA_VERSION:
            raise SchemaError(
                f"the database's pothole schema is version {found}, this software writes {SCHEMA_VERSION}"
            )
        for step in range(found + 1, SCHEMA_VERSION + 1):
            for sql in MIGRATIONS[step]:
                cur.execute(sql)
        if found < SCHEMA_VERSION:
            cur.execute("UPDATE pothole_sync_schema SET version = %s", (SCHEMA_VERSION,))
    return found, SCHEMA_VERSION
