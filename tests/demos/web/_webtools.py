"""Shared pieces of the browser-demonstration tests: a missing tool skips the test with
how to install it, except under CI (CI set), where it fails so no install step is hidden."""

from __future__ import annotations

import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from _require import in_ci

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
                 "--no-first-run", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync"]


def unavailable(what: str, how: str) -> None:
    """Skip (or, under CI, fail) because `what` is missing; `how` says how to install it."""
    message = f"{what} is not available: {how}"
    if in_ci():  # as _require.require decides (CI=false is not CI)
        pytest.fail(f"{message} (CI is set, so this fails instead of skipping)")
    pytest.skip(message)


def require_web_extra() -> None:
    """The web extra's packages, or skip/fail naming the install command."""
    for module in ("starlette", "uvicorn", "sqlalchemy", "alembic", "httpx"):
        try:
            __import__(module)
        except ImportError:
            unavailable(f"the Python package {module}",
                        "pip install -e '.[web]' (make test installs it)")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Server:
    """`mixreplay serve` in a subprocess, on a free port."""

    def __init__(self, db_url: str, *extra: str):
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "mixreplay.cli", "serve", "--db", db_url,
             "--port", str(self.port), *extra],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        )
        import httpx

        deadline = time.monotonic() + 60
        while True:
            if self.proc.poll() is not None:
                raise RuntimeError(f"mixreplay serve exited: {self.proc.stdout.read()}")
            try:
                if httpx.get(self.url + "/api/config", timeout=1).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            if time.monotonic() > deadline:
                self.stop()
                raise RuntimeError("mixreplay serve did not answer within 60 s")
            time.sleep(0.1)

    def stop(self, kill: bool = False) -> None:
        if self.proc.poll() is None:
            (self.proc.kill if kill else self.proc.terminate)()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()


@pytest.fixture
def sqlite_url(tmp_path: Path) -> str:
    return f"sqlite:///{tmp_path / 'demos.sqlite'}"
