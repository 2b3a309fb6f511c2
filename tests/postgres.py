"""
A throwaway PostgreSQL server for the distributed-tuning test: its own data directory, a free local port, and a stop
(and deletion of the data) when the test ends, pass or fail.

The server binaries come from the OS packages (``apt-get install postgresql``: ``.ci/run`` installs them), found on
``PATH`` or in ``/usr/lib/postgresql/<version>/bin``. PostgreSQL refuses to run as root, so under root the server
runs as the unprivileged ``nobody`` user.
"""

import contextlib
import glob
import os
import shutil
import socket
import subprocess
import tempfile
from collections.abc import Iterator
from pathlib import Path

#: Set by ``.ci/run``: a missing server or driver fails the test there instead of skipping it.
REQUIRED = os.environ.get("SB3_QFUNCTIONAL_REQUIRE_POSTGRES") == "1"


def server_binaries() -> Path | None:
    """The folder holding ``initdb`` and ``pg_ctl``, or None."""
    on_path = shutil.which("pg_ctl")
    if on_path and shutil.which("initdb"):
        return Path(os.path.realpath(on_path)).parent
    versions = sorted(glob.glob("/usr/lib/postgresql/*/bin/pg_ctl"), key=lambda path: int(Path(path).parts[4]))
    return Path(versions[-1]).parent if versions else None


def missing() -> str | None:
    """What the test lacks to run, in words (None when nothing is missing)."""
    if server_binaries() is None:
        return "no PostgreSQL server binaries (initdb, pg_ctl): `apt-get install postgresql`"
    try:
        import psycopg  # noqa: F401
    except ImportError:
        return "no psycopg driver: `pip install -e '.[distributed]'`"
    return None


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


@contextlib.contextmanager
def throwaway_server(database: str = "optuna") -> Iterator[str]:
    """Start a server, create ``database`` on it, yield its SQLAlchemy URL; stop it and delete its data afterwards."""
    binaries = server_binaries()
    assert binaries is not None, missing()
    user = "nobody" if os.geteuid() == 0 else None
    data = Path(tempfile.mkdtemp(prefix="sb3qf-postgres-"))  # /tmp, which `nobody` can reach (pytest's tmp_path is 0700)
    if user is not None:
        shutil.chown(data, user)
    port = free_port()

    def run(*command: str) -> None:
        subprocess.run(command, check=True, capture_output=True, user=user, timeout=120)

    started = False
    try:
        run(str(binaries / "initdb"), "-D", str(data / "db"), "-U", "postgres", "--auth=trust", "--encoding=UTF8")
        options = f"-p {port} -k {data} -c listen_addresses=127.0.0.1"
        run(str(binaries / "pg_ctl"), "-D", str(data / "db"), "-l", str(data / "server.log"), "-o", options, "-w", "start")
        started = True
        import psycopg

        with psycopg.connect(f"host=127.0.0.1 port={port} user=postgres dbname=postgres", autocommit=True) as connection:
            connection.execute(f'CREATE DATABASE "{database}"')
        yield f"postgresql+psycopg://postgres@127.0.0.1:{port}/{database}"
    finally:
        if started:
            run(str(binaries / "pg_ctl"), "-D", str(data / "db"), "-m", "immediate", "-w", "stop")
        shutil.rmtree(data, ignore_errors=True)
