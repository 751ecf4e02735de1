"""A real PostgreSQL + PostGIS on loopback for the sync tests (session-scoped), via tools/sync/pg_cluster.py.

Policy when the Debian packages are missing: as root, install them (.ci/install-postgis.sh) and go on; in CI
(env CI=true) never skip: fail loudly; otherwise (not root, not installable) skip with the reason.
Use: ``from pg_server import pg_cluster, pg_db  # noqa: F401`` in a test module, then the fixtures
``pg_cluster`` (the running cluster) and ``pg_db`` (a fresh database with PostGIS, owned by the
password-authenticated role ``sync``; yields a :class:`Db`).
"""

from __future__ import annotations

import itertools
import os
import subprocess
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from tools.sync.pg_cluster import LocalCluster, missing_reason

ROOT = Path(__file__).resolve().parents[1]
SYNC_ROLE = "sync"
SYNC_PASSWORD = "sync-test-password"
_names = itertools.count()


def _in_ci() -> bool:
    return os.environ.get("CI", "").lower() in ("1", "true", "yes")


def ensure_postgres() -> None:
    """Install what is missing when we may; fail (CI) or skip (elsewhere) when we cannot."""
    reason = missing_reason()
    if reason is None:
        return
    if os.geteuid() == 0:
        res = subprocess.run(["sh", str(ROOT / ".ci" / "install-postgis.sh")], capture_output=True, text=True)
        reason = missing_reason()
        if reason is None:
            return
        reason = f"{reason}; install-postgis.sh said: {(res.stderr or res.stdout).strip()[-500:]}"
    if _in_ci():
        pytest.fail(f"PostgreSQL/PostGIS needed in CI and not available: {reason}", pytrace=False)
    pytest.skip(f"PostgreSQL/PostGIS not available (not root, cannot install): {reason}")


@dataclass
class Db:
    cluster: LocalCluster
    name: str

    @property
    def url(self) -> str:
        """The URL the sync is given (no password: it comes from PGPASSWORD, see env)."""
        return self.cluster.url(self.name, SYNC_ROLE)

    @property
    def env(self) -> dict[str, str]:
        return {**os.environ, "PGPASSWORD": SYNC_PASSWORD}

    def query(self, sql: str, params: tuple[object, ...] = ()) -> list[tuple[object, ...]]:
        with self.cluster.admin(self.name) as conn:
            return conn.execute(sql, params).fetchall()  # type: ignore[arg-type]


@pytest.fixture(scope="session")
def pg_cluster() -> Iterator[LocalCluster]:
    ensure_postgres()
    cluster = LocalCluster().start()
    try:
        cluster.create_role(SYNC_ROLE, SYNC_PASSWORD)
        yield cluster
    finally:
        cluster.stop()


def new_db(cluster: LocalCluster) -> Db:
    """A fresh database with PostGIS, owned by the sync role."""
    name = f"t{os.getpid()}_{next(_names)}"
    cluster.create_database(name, owner=SYNC_ROLE)
    return Db(cluster, name)


@pytest.fixture
def pg_db(pg_cluster: LocalCluster) -> Db:
    return new_db(pg_cluster)
