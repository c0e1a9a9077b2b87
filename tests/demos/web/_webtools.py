"""Shared pieces of the browser-demonstration tests: a missing tool skips the test with
how to install it, except under CI (CI set), where it fails so no install step is hidden."""

from __future__ import annotations

import queue
import socket
import subprocess
import sys
import threading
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
    """`mixreplay serve` in a subprocess on a port it picks itself (`--port 0`; the port is
    read from its "serving on" line, so two servers started at once never race for one)."""

    def __init__(self, db_url: str, *extra: str):
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "mixreplay.cli", "serve", "--db", db_url, "--port", "0",
             *extra],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        )
        import httpx

        lines: queue.Queue[str] = queue.Queue()
        threading.Thread(target=lambda: [lines.put(x) for x in self.proc.stdout],
                         daemon=True).start()  # the output, line by line, until it closes
        deadline = time.monotonic() + 60
        seen: list[str] = []
        while True:
            try:
                line = lines.get(timeout=0.5)
            except queue.Empty:
                line = None
            if line is not None:
                seen.append(line)
                if line.startswith("serving on http://127.0.0.1:"):
                    self.port = int(line.split(":")[2].split("/")[0])
                    break
            elif self.proc.poll() is not None:
                raise RuntimeError(f"mixreplay serve exited: {''.join(seen)}")
            if time.monotonic() > deadline:
                self.stop()
                raise RuntimeError("mixreplay serve did not start within 60 s")
        self.url = f"http://127.0.0.1:{self.port}"
        while True:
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


def join_standing_still(url: str, db_url: str, name: str, layouts: int,
                        steps: int) -> tuple[str, str]:
    """Join `url` as `name` (or `name-2`, `name-3`, ... ) until none of the operator's
    first `layouts` layouts ends within `steps` no-op steps; returns (name, token).

    Goal and agent start independently uniform, so on about 0.7 % of layouts the agent
    starts inside the goal radius and standing still succeeds; the tests that count
    no-op steps need layouts where it does not.
    """
    import httpx
    import jax
    import jax.numpy as jnp
    import sqlalchemy as sa

    from mixreplay.demos.keyboard import layout_seeds
    from mixreplay.demos.web import db
    from mixreplay.demos.web.game import key_action
    from mixreplay.env import core

    params = core.EnvParams()

    @jax.jit
    def ends(seed):
        def one(state, _):
            _, state, _, term, trunc, _ = core.step(None, state, key_action(0), params)
            return state, term | trunc
        return jax.lax.scan(one, core.reset_to_seed(seed, params)[1], None, steps)[1].any()

    engine = db.make_engine(db_url)
    try:
        for attempt in range(1, 50):
            who = name if attempt == 1 else f"{name}-{attempt}"
            token = httpx.post(url + "/api/join",
                               json={"name": who, "consent": True}).json()["token"]
            with engine.connect() as conn:
                seed = conn.execute(sa.select(db.operators.c.sequence_seed)
                                    .where(db.operators.c.name == who)).scalar_one()
            if not any(bool(ends(jnp.int32(s))) for s in layout_seeds(seed, 0, layouts)):
                return who, token
    finally:
        engine.dispose()
    raise RuntimeError(f"no operator among 49 whose first {layouts} layouts outlast "
                       f"{steps} no-op steps")


@pytest.fixture
def sqlite_url(tmp_path: Path) -> str:
    return f"sqlite:///{tmp_path / 'demos.sqlite'}"
