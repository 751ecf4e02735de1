"""The sync target interface, and which target a URL names.

A target receives batches of reports (and of drive tracks); each ``deliver_*`` call is ONE transaction on
the target: it returns only after the batch is committed there, and raises :class:`TargetError` when it
is not (then nothing of the batch is assumed delivered). Delivering the same report revision twice must
leave the target as delivering it once (idempotent by UUID).

URLs: ``postgresql://...`` (or ``postgres://``): PostGIS, every libpq parameter in the URL (sslmode,
sslrootcert, connect_timeout, options=-csearch_path%3Dschema ...); ``file:PATH.gpkg``, ``file:PATH.geojson``;
``file``: the embedded default, a GeoPackage beside the queue (``<queue>.gpkg``).
"""

from __future__ import annotations

import abc
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import parse_qsl, urlencode, urlsplit, urlunsplit

from edge.queue.store import DEFAULT_TARGET
from tools.sync.records import Report, Track


class TargetError(RuntimeError):
    """A batch was not committed on the target.

    kind: ``unavailable`` (connection refused or lost, server down, timeout: retry with backoff),
    ``refused`` (authentication, permission, missing PostGIS, a schema newer than this software: a person
    must act; not retried) or ``rejected`` (the target refused this data: the batch is split to find the
    record, which is marked failed with the reason).
    """

    def __init__(self, message: str, kind: str) -> None:
        super().__init__(message)
        self.kind = kind


class UrlError(ValueError):
    """Not a sync target URL this tool knows."""


class Target(abc.ABC):
    name: str  # the outbox key of this target
    max_batch: int | None = None  # a target that rewrites itself per batch wants few, large batches

    @abc.abstractmethod
    def open(self) -> None:
        """Connect and create or migrate the target's schema (one transaction); TargetError if not."""

    @abc.abstractmethod
    def deliver_reports(self, reports: list[Report]) -> None:
        """Upsert the reports by UUID in one transaction."""

    @abc.abstractmethod
    def deliver_tracks(self, tracks: list[Track]) -> None:
        """Insert the drive tracks (immutable) in one transaction."""

    @abc.abstractmethod
    def close(self) -> None: ...

    def describe(self) -> str:
        return self.name


@dataclass(frozen=True)
class TargetSpec:
    kind: str  # postgis | gpkg | geojson
    key: str  # the outbox key (the URL with any password removed)
    url: str  # what to connect to / write (password kept, if any)
    path: Path | None = None


def strip_password(url: str) -> str:
    """The URL without a password (in the authority or as a ?password= parameter)."""
    parts = urlsplit(url)
    netloc = parts.netloc
    if "@" in netloc:
        auth, host = netloc.rsplit("@", 1)
        user = auth.split(":", 1)[0]
        netloc = f"{user}@{host}"
    query = urlencode([(k, v) for k, v in parse_qsl(parts.query, keep_blank_values=True) if k != "password"])
    return urlunsplit((parts.scheme, netloc, parts.path, query, parts.fragment))


def parse_target(url: str, queue_path: Path) -> TargetSpec:
    if url == DEFAULT_TARGET:
        return TargetSpec("gpkg", url, url, queue_path.with_suffix(".gpkg"))
    if url.startswith(("postgresql://", "postgres://")):
        return TargetSpec("postgis", strip_password(url), url)
    if url.startswith("file:"):
        raw = url[len("file:") :]
        if raw.startswith("//"):
            raw = raw[2:]
        if not raw:
            raise UrlError(f"{url!r}: no path after file:")
        path = Path(raw)
        suffix = path.suffix.lower()
        if suffix == ".gpkg":
            return TargetSpec("gpkg", url, url, path)
        if suffix in (".geojson", ".json"):
            return TargetSpec("geojson", url, url, path)
        raise UrlError(f"{url!r}: a file target must end in .gpkg or .geojson")
    raise UrlError(f"{url!r}: not a sync target (postgresql://..., file:PATH.gpkg, file:PATH.geojson or 'file')")


def open_target(spec: TargetSpec, *, merge_gate_m: float, evidence: bool) -> Target:
    """The target object for a spec (imported lazily: a file sync does not need psycopg)."""
    if spec.kind == "postgis":
        from tools.sync.postgis import PostgisTarget

        return PostgisTarget(spec.key, spec.url, merge_gate_m=merge_gate_m, evidence=evidence)
    from tools.sync.filetarget import GeoJsonTarget, GeoPackageTarget

    assert spec.path is not None
    if spec.kind == "gpkg":
        return GeoPackageTarget(spec.key, spec.path, evidence=evidence)
    return GeoJsonTarget(spec.key, spec.path)
