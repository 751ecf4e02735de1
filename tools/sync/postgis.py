"""The PostgreSQL/PostGIS target (psycopg 3).

One batch = one transaction: take the merge lock (pg_advisory_xact_lock), COPY the reports into a
session-temporary staging table, upsert ``pothole_report`` by UUID (a row changes only for a newer
revision, so delivering the same revision again is a no-op), merge the new reports into ``pothole``
(tools/sync/pg_merge.py), commit. A connection lost at any point rolls all of it back on the server.
Connection, authentication and TLS are libpq's: every parameter in the URL is passed through
(``?sslmode=verify-full&sslrootcert=...``, ``connect_timeout``, ``options``), passwords from PGPASSWORD,
PGPASSFILE or ~/.pgpass (the outbox key of a target never holds the password).
"""

from __future__ import annotations

import logging

import psycopg
from psycopg import errors as pgerrors
from psycopg.conninfo import conninfo_to_dict
from psycopg.types.json import Jsonb

from edge.queue.store import MEASUREMENT_FIELDS
from tools.sync import pg_merge, pg_schema
from tools.sync.records import Report, Track
from tools.sync.target import Target, TargetError

log = logging.getLogger("tools.sync")

_STAGE_COLUMNS = (
    "uuid",
    "vehicle",
    "revision",
    "lon",
    "lat",
    "position_sigma_m",
    *MEASUREMENT_FIELDS,
    "status",
    "observations",
    "passes_seen",
    "passes_not_seen",
    "not_seen_streak",
    "first_seen_ns",
    "last_seen_ns",
    "created_ns",
    "updated_ns",
    "drive_id",
    "pipelines",
    "outline_enu_m",
    "provenance",
    "evidence_jpeg",
)

_STAGE = """
CREATE TEMP TABLE IF NOT EXISTS pothole_sync_stage (
    uuid uuid, vehicle text, revision integer, lon double precision, lat double precision,
    position_sigma_m double precision, depth_max_m double precision, depth_mean_m double precision,
    area_m2 double precision, volume_m3 double precision, length_m double precision, width_m double precision,
    severity_fhwa text, severity_astm text, score double precision, status text, observations integer,
    passes_seen integer, passes_not_seen integer, not_seen_streak integer, first_seen_ns bigint,
    last_seen_ns bigint, created_ns bigint, updated_ns bigint, drive_id text, pipelines text[],
    outline_enu_m jsonb, provenance jsonb, evidence_jpeg bytea
) ON COMMIT DELETE ROWS
"""

_COPIED = ("uuid", "vehicle", "revision")  # then geom, then the rest
_REST = [c for c in _STAGE_COLUMNS if c not in ("uuid", "vehicle", "revision", "lon", "lat")]
_UPSERT = f"""
INSERT INTO pothole_report AS r (uuid, vehicle, revision, geom, {", ".join(_REST)}, first_seen, last_seen, updated_at)
SELECT uuid, vehicle, revision, ST_SetSRID(ST_MakePoint(lon, lat), 4326), {", ".join(_REST)},
    to_timestamp(first_seen_ns::double precision / 1e9), to_timestamp(last_seen_ns::double precision / 1e9), now()
FROM pothole_sync_stage
ON CONFLICT (uuid) DO UPDATE SET
    vehicle = EXCLUDED.vehicle, revision = EXCLUDED.revision, geom = EXCLUDED.geom,
    {", ".join(f"{c} = EXCLUDED.{c}" for c in _REST)},
    first_seen = EXCLUDED.first_seen, last_seen = EXCLUDED.last_seen, updated_at = now()
WHERE EXCLUDED.revision > r.revision
RETURNING r.uuid::text, r.pothole_id
"""

_TRACK = """
INSERT INTO drive_track (vehicle, drive_id, track_id, start_ns, end_ns, start_time, end_time, half_width_m,
    times_ns, geom)
VALUES (%s, %s, %s, %s, %s, to_timestamp(%s::double precision / 1e9), to_timestamp(%s::double precision / 1e9),
    %s, %s, ST_GeomFromText(%s, 4326))
ON CONFLICT (vehicle, drive_id, track_id) DO NOTHING
"""

# connection failures a person must fix (not worth retrying)
_REFUSED_CONNECT = (
    "password authentication failed",
    "authentication failed",
    "no pg_hba.conf entry",
    "does not exist",
    "password is required",
    "no password supplied",
    "certificate",
    "ssl",
    "permission denied",
)


def classify(exc: psycopg.Error) -> str:
    """unavailable | refused | rejected for a psycopg error."""
    if isinstance(exc, pgerrors.InsufficientPrivilege | pgerrors.InvalidAuthorizationSpecification):
        return "refused"
    if isinstance(exc, pgerrors.InvalidPassword):
        return "refused"
    if isinstance(exc, psycopg.OperationalError | psycopg.InterfaceError):
        return "unavailable"
    if isinstance(exc, psycopg.DataError | psycopg.IntegrityError):
        return "rejected"
    return "refused"  # a schema someone changed, an unknown function: a person must look


def _wkt_line(t: Track) -> str:
    coords = [(lon, lat) for _t, lat, lon in t.points]
    if len(coords) == 1:
        coords = coords * 2
    return "LINESTRING(" + ", ".join(f"{x!r} {y!r}" for x, y in coords) + ")"


class PostgisTarget(Target):
    def __init__(self, name: str, url: str, *, merge_gate_m: float, evidence: bool = True) -> None:
        self.name = name
        self.url = url
        self.merge_gate_m = merge_gate_m
        self.evidence = evidence
        self.conn: psycopg.Connection[tuple[object, ...]] | None = None
        self.joined = 0
        self.founded = 0

    def describe(self) -> str:
        return f"PostGIS {self.name}"

    def _params(self) -> dict[str, str]:
        given = conninfo_to_dict(self.url)
        extra: dict[str, str] = {}
        if "application_name" not in given:
            extra["application_name"] = "pothole-sync"
        if "connect_timeout" not in given:
            extra["connect_timeout"] = "10"
        return extra

    def open(self) -> None:
        self.close()
        try:
            conn = psycopg.connect(self.url, autocommit=True, **self._params())  # type: ignore[arg-type]
        except psycopg.Error as exc:
            msg = " ".join(str(exc).split()) or type(exc).__name__
            text = str(exc).lower()
            kind = "refused" if any(s in text for s in _REFUSED_CONNECT) else "unavailable"
            raise TargetError(f"cannot connect to {self.name}: {msg}", kind) from exc
        try:
            found, now = pg_schema.migrate(conn)
            if found != now:
                log.info("target %s: schema migrated from version %d to %d", self.name, found, now)
            with conn.transaction():
                conn.execute(_STAGE)
        except pg_schema.SchemaError as exc:
            conn.close()
            raise TargetError(f"{self.name}: {exc}", "refused") from exc
        except psycopg.Error as exc:
            conn.close()
            raise TargetError(f"{self.name}: schema: {exc}", classify(exc)) from exc
        self.conn = conn

    def _ready(self) -> psycopg.Connection[tuple[object, ...]]:
        if self.conn is None or self.conn.closed or self.conn.broken:
            self.open()
        assert self.conn is not None
        return self.conn

    def _fail(self, exc: psycopg.Error, what: str) -> TargetError:
        kind = classify(exc)
        if kind == "unavailable" and self.conn is not None:
            self.conn.close()
            self.conn = None
        primary = exc.diag.message_primary if hasattr(exc, "diag") else None
        return TargetError(f"{self.name}: {what}: {primary or exc}", kind)

    def _row(self, r: Report) -> tuple[object, ...]:
        p = r.pothole
        return (
            p.uuid,
            r.vehicle,
            p.revision,
            p.lon_deg,
            p.lat_deg,
            p.position_sigma_m,
            p.depth_max_m,
            p.depth_mean_m,
            p.area_m2,
            p.volume_m3,
            p.length_m,
            p.width_m,
            p.severity_fhwa,
            p.severity_astm,
            p.score,
            p.status,
            p.observations,
            p.passes_seen,
            p.passes_not_seen,
            p.not_seen_streak,
            p.first_seen_ns,
            p.last_seen_ns,
            p.created_ns,
            p.updated_ns,
            p.drive_id,
            list(p.pipelines),
            Jsonb(p.outline_enu_m),
            Jsonb(r.provenance),
            r.evidence_jpeg if self.evidence else None,
        )

    def deliver_reports(self, reports: list[Report]) -> None:
        conn = self._ready()
        try:
            with conn.transaction(), conn.cursor() as cur:
                cur.execute("SELECT pg_advisory_xact_lock(%s)", (pg_schema.MERGE_LOCK,))
                with cur.copy(f"COPY pothole_sync_stage ({', '.join(_STAGE_COLUMNS)}) FROM STDIN") as cp:
                    for r in reports:
                        cp.write_row(self._row(r))
                cur.execute(_UPSERT)
                changed = [str(u) for u, _pid in cur.fetchall()]
                joined, founded = pg_merge.merge(cur, changed, self.merge_gate_m)
                self.joined += joined
                self.founded += founded
        except psycopg.Error as exc:
            raise self._fail(exc, "upload") from exc

    def deliver_tracks(self, tracks: list[Track]) -> None:
        conn = self._ready()
        rows = [
            (
                t.vehicle,
                t.drive_id,
                t.track_id,
                t.start_ns,
                t.end_ns,
                t.start_ns,
                t.end_ns,
                t.half_width_m,
                [p[0] for p in t.points],
                _wkt_line(t),
            )
            for t in tracks
        ]
        try:
            with conn.transaction(), conn.cursor() as cur:
                cur.executemany(_TRACK, rows)
        except psycopg.Error as exc:
            raise self._fail(exc, "drive tracks") from exc

    def close(self) -> None:
        if self.conn is not None:
            try:
                self.conn.close()
            finally:
                self.conn = None
