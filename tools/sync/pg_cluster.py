"""A throwaway PostgreSQL cluster on loopback, for the tests and the benchmark (never for production).

initdb + pg_ctl from Debian's packages (/usr/lib/postgresql/<major>/bin), a random free port on 127.0.0.1,
the unix socket in the cluster's own directory. PostgreSQL refuses to run as root, so when we are root the
cluster directory is owned by the ``postgres`` user and every server command runs through ``runuser``.
Authentication: ``trust`` on the unix socket (the admin connection), ``scram-sha-256`` over TCP (so a wrong
password is a real failure). ``template_postgis`` is a database with the extension, to copy per test.
"""

from __future__ import annotations

import glob
import os
import pwd
import shutil
import subprocess
import tempfile
from pathlib import Path

import psycopg

from tools.net import free_port

SUPERUSER = "postgres"


class ClusterError(RuntimeError):
    """PostgreSQL binaries or PostGIS are missing, or the cluster did not start (the reason is named)."""


def pg_bindir() -> Path | None:
    """The newest Debian PostgreSQL bin directory that has initdb, or None."""
    found = sorted(glob.glob("/usr/lib/postgresql/*/bin/initdb"), key=lambda p: int(Path(p).parts[-3]))
    env = os.environ.get("POTHOLE_PG_BINDIR")
    if env and (Path(env) / "initdb").exists():
        return Path(env)
    return Path(found[-1]).parent if found else None


def postgis_available(bindir: Path) -> bool:
    major = bindir.parts[-2]
    return Path(f"/usr/share/postgresql/{major}/extension/postgis.control").exists()


def missing_reason() -> str | None:
    """Why a cluster with PostGIS cannot be started here, or None when it can."""
    bindir = pg_bindir()
    if bindir is None:
        return "PostgreSQL server binaries not found (/usr/lib/postgresql/*/bin/initdb); run .ci/install-postgis.sh"
    if not postgis_available(bindir):
        return f"PostGIS is not installed for PostgreSQL {bindir.parts[-2]}; run .ci/install-postgis.sh"
    if os.geteuid() == 0:
        try:
            pwd.getpwnam(SUPERUSER)
        except KeyError:
            return "running as root and there is no 'postgres' user to run the server as"
        if shutil.which("runuser") is None:
            return "running as root and runuser is missing (package util-linux)"
    return None


class LocalCluster:
    """Start with :meth:`start`, stop with :meth:`stop` (or use as a context manager)."""

    def __init__(self, base: Path | None = None) -> None:
        reason = missing_reason()
        if reason:
            raise ClusterError(reason)
        self.bindir = pg_bindir() or Path()
        self.root = Path(tempfile.mkdtemp(prefix="pothole-pg-", dir=str(base) if base else None))
        self.data = self.root / "data"
        self.sock = self.root / "sock"
        self.port = free_port()
        self.as_root = os.geteuid() == 0
        self.running = False
        self.opts = ""

    # -- commands as the server's user -------------------------------------------------------------

    def _cmd(self, *args: str) -> list[str]:
        cmd = [str(self.bindir / args[0]), *args[1:]]
        return ["runuser", "-u", SUPERUSER, "--", *cmd] if self.as_root else cmd

    def _run(self, *args: str, timeout: float = 120) -> None:
        res = subprocess.run(self._cmd(*args), capture_output=True, text=True, timeout=timeout)
        if res.returncode != 0:
            raise ClusterError(f"{args[0]} failed ({res.returncode}): {res.stderr.strip() or res.stdout.strip()}")

    def start(self) -> LocalCluster:
        self.sock.mkdir()
        if self.as_root:
            pw = pwd.getpwnam(SUPERUSER)
            for p in (self.root, self.sock):
                os.chown(p, pw.pw_uid, pw.pw_gid)
        self._run(
            "initdb",
            "-D",
            str(self.data),
            "-U",
            SUPERUSER,
            "--auth-local=trust",
            "--auth-host=scram-sha-256",
            "--encoding=UTF8",
            "--no-sync",
            "--locale=C",
        )
        opts = (
            f"-c port={self.port} -c listen_addresses=127.0.0.1 -c unix_socket_directories={self.sock} "
            "-c fsync=off -c synchronous_commit=off -c full_page_writes=off -c max_connections=60 "
            "-c shared_buffers=64MB"
        )
        self.opts = opts
        self._run("pg_ctl", "-D", str(self.data), "-o", opts, "-l", str(self.root / "server.log"), "-w", "start")
        self.running = True
        with self.admin() as conn:
            conn.execute("CREATE DATABASE template_postgis")
        with self.admin("template_postgis") as conn:
            conn.execute("CREATE EXTENSION postgis")
        return self

    def stop(self) -> None:
        if self.running:
            try:
                self._run("pg_ctl", "-D", str(self.data), "-m", "immediate", "-w", "stop", timeout=60)
            finally:
                self.running = False
        self.opts = ""
        shutil.rmtree(self.root, ignore_errors=True)

    def pause(self) -> None:
        """Stop the server, keeping its data (a 'server down' test); :meth:`resume` starts it again."""
        self._run("pg_ctl", "-D", str(self.data), "-m", "fast", "-w", "stop", timeout=60)

    def resume(self) -> None:
        self._run("pg_ctl", "-D", str(self.data), "-o", self.opts, "-l", str(self.root / "server.log"), "-w", "start")

    def __enter__(self) -> LocalCluster:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # -- connecting ----------------------------------------------------------------------------------

    def admin(self, dbname: str = "postgres") -> psycopg.Connection[tuple[object, ...]]:
        """A superuser connection over the unix socket (autocommit)."""
        return psycopg.connect(host=str(self.sock), port=self.port, user=SUPERUSER, dbname=dbname, autocommit=True)

    def create_database(self, name: str, owner: str = SUPERUSER) -> None:
        with self.admin() as conn:
            conn.execute(f'CREATE DATABASE "{name}" TEMPLATE template_postgis OWNER "{owner}"')

    def create_role(self, name: str, password: str) -> None:
        with self.admin() as conn:
            conn.execute(f"CREATE ROLE \"{name}\" LOGIN PASSWORD '{password}'")

    def url(self, dbname: str, user: str = SUPERUSER, password: str | None = None) -> str:
        """A libpq URL over TCP loopback (password authentication)."""
        auth = f"{user}:{password}@" if password else f"{user}@"
        return f"postgresql://{auth}127.0.0.1:{self.port}/{dbname}"
