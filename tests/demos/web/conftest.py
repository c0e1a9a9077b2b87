"""Fixtures of the browser-demonstration tests: `pg_url`, a real PostgreSQL server started
from Debian's postgresql package (initdb + pg_ctl in a temporary directory, run as the
`postgres` user when we are root), one per test module."""

from __future__ import annotations

import glob
import os
import pwd
import shutil
import subprocess
import tempfile

import pytest
from _webtools import free_port, unavailable

HOW = "apt-get install postgresql (make system-deps does it as root)"


def pg_bin(name: str) -> str:
    found = sorted(glob.glob(f"/usr/lib/postgresql/*/bin/{name}")) or (
        [shutil.which(name)] if shutil.which(name) else [])
    if not found:
        unavailable(f"PostgreSQL's {name}", HOW)
    return found[-1]


@pytest.fixture(scope="module")
def pg_url():
    try:
        import psycopg  # noqa: F401
    except ImportError:
        unavailable("the Python package psycopg", "pip install -e '.[web]'")
    initdb, pg_ctl = pg_bin("initdb"), pg_bin("pg_ctl")
    as_user: list[str] = []
    root = tempfile.mkdtemp(prefix="mixreplay-pg-")
    if os.geteuid() == 0:  # PostgreSQL refuses to run as root
        try:
            pw = pwd.getpwnam("postgres")
        except KeyError:
            unavailable("a 'postgres' system user", HOW)
        os.chown(root, pw.pw_uid, pw.pw_gid)
        as_user = ["runuser", "-u", "postgres", "--"]
    data, port = os.path.join(root, "data"), free_port()
    try:
        subprocess.run([*as_user, initdb, "-D", data, "-A", "trust", "-U", "postgres",
                        "--no-sync", "-E", "UTF8"], check=True, capture_output=True, timeout=120)
        subprocess.run([*as_user, pg_ctl, "-D", data, "-l", os.path.join(root, "log"), "-w",
                        "-t", "60", "-o", f"-k {root} -p {port} -c listen_addresses='' -F",
                        "start"], check=True, capture_output=True, timeout=90)
    except (subprocess.CalledProcessError, subprocess.TimeoutExpired, OSError) as e:
        shutil.rmtree(root, ignore_errors=True)
        detail = getattr(e, "stderr", b"") or b""
        unavailable(f"a PostgreSQL server ({e}; {detail.decode(errors='replace')[-300:]})", HOW)
    try:
        yield f"postgresql://postgres@/postgres?host={root}&port={port}"
    finally:
        subprocess.run([*as_user, pg_ctl, "-D", data, "-m", "immediate", "stop"],
                       capture_output=True, timeout=60)
        shutil.rmtree(root, ignore_errors=True)
