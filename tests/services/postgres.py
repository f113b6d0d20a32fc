"""A throwaway PostgreSQL cluster for the tests: Debian's `postgresql-15` server, run as the
`postgres` user (the server refuses to run as root) on a free loopback port, removed afterwards."""

from __future__ import annotations

import contextlib
import os
import pwd
import shutil
import socket
import subprocess
import tempfile
import uuid
from collections.abc import Iterator
from pathlib import Path

#: What to do when the server is not there (CI must say so, never skip).
INSTALL = "apt-get install -y postgresql-15  (Debian's PostgreSQL 15 server; `make test` installs it as root)"
SUPERUSER = "ilsg"


def bindir() -> Path:
    """The folder of `initdb` and `pg_ctl`, as `pg_config --bindir` names it."""
    try:
        out = subprocess.run(["pg_config", "--bindir"], capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        out = "/usr/lib/postgresql/15/bin"
    path = Path(out)
    if not (path / "initdb").exists() or not (path / "pg_ctl").exists():
        raise FileNotFoundError(f"no PostgreSQL server (initdb, pg_ctl) in {path}: {INSTALL}")
    return path


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _as_postgres(args: list[str], **kwargs) -> subprocess.CompletedProcess:
    cmd = args if os.geteuid() != 0 else ["runuser", "-u", "postgres", "--", *args]
    return subprocess.run(cmd, capture_output=True, text=True, check=True, **kwargs)


@contextlib.contextmanager
def cluster() -> Iterator[str]:
    """Start a cluster and yield its superuser URL (`postgresql://ilsg@127.0.0.1:PORT/postgres`)."""
    bins = bindir()
    # Not under pytest's tmp folder: that one is private to root, and the server runs as `postgres`.
    data = Path(tempfile.mkdtemp(prefix="ilsg-pg-"))
    if os.geteuid() == 0:
        user = pwd.getpwnam("postgres")
        os.chown(data, user.pw_uid, user.pw_gid)
    port = _free_port()
    try:
        _as_postgres([str(bins / "initdb"), "-D", str(data / "db"), "-A", "trust", "-U", SUPERUSER, "-E", "UTF8"])
        _as_postgres([str(bins / "pg_ctl"), "-D", str(data / "db"), "-w", "-l", str(data / "log"), "-o",
                      f"-p {port} -k {data} -c listen_addresses=127.0.0.1 -c fsync=off "
                      "-c synchronous_commit=off -c full_page_writes=off -c max_connections=200", "start"])
        try:
            yield f"postgresql://{SUPERUSER}@127.0.0.1:{port}/postgres"
        finally:
            _as_postgres([str(bins / "pg_ctl"), "-D", str(data / "db"), "-m", "fast", "-w", "stop"])
    finally:
        shutil.rmtree(data, ignore_errors=True)


def create_database(server_url: str) -> str:
    """A new empty database on the server; returns its URL."""
    import psycopg2

    name = f"t_{uuid.uuid4().hex[:12]}"
    con = psycopg2.connect(server_url)
    con.autocommit = True
    try:
        with con.cursor() as cur:
            cur.execute(f'CREATE DATABASE "{name}"')
    finally:
        con.close()
    return server_url.rsplit("/", 1)[0] + f"/{name}"


def query(url: str, sql: str, params: tuple = ()) -> list[tuple]:
    """Rows of one statement, straight from the server (what a test checks the storage against)."""
    import psycopg2

    con = psycopg2.connect(url.replace("postgresql+psycopg2://", "postgresql://", 1))  # libpq knows no driver
    try:
        with con.cursor() as cur:
            cur.execute(sql, params)
            rows = cur.fetchall() if cur.description else []
        con.commit()
        return rows
    finally:
        con.close()
