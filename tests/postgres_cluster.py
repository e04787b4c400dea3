"""A throwaway PostgreSQL cluster for the suite's `postgres_server` fixture and the benchmarks.

Finds the PostgreSQL binaries, installs Debian's `postgresql` when they are missing and we are
root, starts a cluster listening only on a unix socket in a temporary folder (as an
unprivileged user: initdb refuses root), and stops and removes it at the end. Throwaway, so
initdb runs with --no-sync and the server with fsync=off. No pytest here: what cannot be had
raises PostgresUnavailable with the reason, and the fixture turns that into a failed test.
"""

from __future__ import annotations

import glob
import itertools
import os
import pwd
import shutil
import subprocess
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import TypedDict

PORT = 5432  # only names the socket file: the server listens on no TCP address
_database_numbers = itertools.count(1)


class PostgresServer(TypedDict):
    """Where to connect: the socket's folder, the port that names the socket, the superuser."""

    socket_dir: str
    port: int
    user: str


class PostgresUnavailable(Exception):
    """No throwaway cluster could be had; the message says why."""


def _postgres_bindir() -> Path | None:
    for candidate in sorted(glob.glob("/usr/lib/postgresql/*/bin"), reverse=True):
        if Path(candidate, "initdb").exists() and Path(candidate, "pg_ctl").exists():
            return Path(candidate)
    initdb = shutil.which("initdb")
    return Path(initdb).parent if initdb and shutil.which("pg_ctl") else None


def _install_postgres() -> str:
    """apt-get install postgresql (Debian), updating the lists first if the install alone fails."""
    env = {**os.environ, "DEBIAN_FRONTEND": "noninteractive"}
    install = ["apt-get", "install", "-y", "-q", "--no-install-recommends", "postgresql"]
    result = subprocess.run(install, capture_output=True, text=True, env=env)
    if result.returncode != 0:
        subprocess.run(["apt-get", "update", "-q"], capture_output=True, text=True, env=env)
        result = subprocess.run(install, capture_output=True, text=True, env=env)
    return (result.stdout + result.stderr)[-2000:]


def _server_user(who: str) -> str | None:
    """Who runs the server: ourselves unless we are root; then `postgres` (or `nobody`)."""
    if os.geteuid() != 0:
        return None
    for name in ("postgres", "nobody"):
        try:
            pwd.getpwnam(name)
            return name
        except KeyError:
            continue
    raise PostgresUnavailable(f"{who}: running as root and there is no 'postgres' or 'nobody' user to run the server")


def _as(user: str | None, command: list[str]) -> list[str]:
    return command if user is None else ["runuser", "-u", user, "--", *command]


@contextmanager
def postgres_cluster(who: str = "PostgreSQL tests") -> Iterator[PostgresServer]:
    """A running throwaway cluster until the block ends; `who` begins the reason when there is none."""
    bindir = _postgres_bindir()
    install_log = ""
    if bindir is None and os.geteuid() == 0 and shutil.which("apt-get"):
        install_log = _install_postgres()
        bindir = _postgres_bindir()
    if bindir is None:
        raise PostgresUnavailable(
            f"{who} need the server binaries (initdb, pg_ctl) and none were found; "
            "`apt-get install postgresql` as root provides them. " + install_log
        )
    user = _server_user(who)
    folder = Path(tempfile.mkdtemp(prefix="exo-pg-"))
    try:
        if user is not None:
            shutil.chown(folder, user=user)
        data = folder / "data"
        log = folder / "server.log"
        # --no-sync: a throwaway cluster (its server runs with fsync=off too); on a busy machine the
        # flush is half of initdb.
        initdb_args = ["-D", str(data), "-U", "exo", "-A", "trust", "-E", "UTF8", "--no-locale", "--no-sync"]
        initdb = subprocess.run(_as(user, [str(bindir / "initdb"), *initdb_args]), capture_output=True, text=True)
        if initdb.returncode != 0:
            raise PostgresUnavailable(f"{who}: initdb failed: {initdb.stderr.strip()[-1000:]}")
        options = f"-k {folder} -c listen_addresses='' -p {PORT} -c fsync=off"
        pg_ctl = [str(bindir / "pg_ctl"), "-D", str(data)]
        start = subprocess.run(
            _as(user, [*pg_ctl, "-l", str(log), "-o", options, "-w", "-t", "60", "start"]),
            capture_output=True,
            text=True,
        )
        if start.returncode != 0:
            detail = log.read_text()[-1000:] if log.exists() else start.stderr
            raise PostgresUnavailable(f"{who}: the server did not start: {detail}")
        try:
            yield {"socket_dir": str(folder), "port": PORT, "user": "exo"}
        finally:
            subprocess.run(_as(user, [*pg_ctl, "-m", "immediate", "-w", "stop"]), capture_output=True, text=True)
    finally:
        shutil.rmtree(folder, ignore_errors=True)


def new_postgres_database(server: PostgresServer, template: str = "template1") -> str:
    """A new database on the server, a copy of `template` (by default empty); returns its SQLAlchemy URL."""
    import psycopg

    name = f"exo_test_{os.getpid()}_{next(_database_numbers)}"
    with psycopg.connect(
        host=server["socket_dir"], port=server["port"], user=server["user"], dbname="postgres", autocommit=True
    ) as connection:
        connection.execute(f'CREATE DATABASE "{name}" TEMPLATE "{template}"')
    return f"postgresql+psycopg://{server['user']}@/{name}?host={server['socket_dir']}&port={server['port']}"
