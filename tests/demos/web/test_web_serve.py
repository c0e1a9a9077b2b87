"""`mixreplay serve` as a process: a server killed with SIGKILL loses only the episode in
play (tokens and finished episodes survive a restart), and a short load test: 50
simulated players at once for a few seconds, nothing acknowledged is lost."""

from __future__ import annotations

import asyncio
import socket
import subprocess
import sys

import httpx
import sqlalchemy as sa
from _webtools import Server, require_web_extra

require_web_extra()

from mixreplay.demos.web import db  # noqa: E402
from mixreplay.demos.web.loadgen import check_database, run_players  # noqa: E402


def play(url, h, digest, codes):
    ep = httpx.post(url + "/api/episodes", headers=h).json()
    body = {"layout_seed": ep["layout_seed"], "params_digest": digest, "start": 0,
            "keys": codes}
    r = httpx.post(f"{url}/api/episodes/{ep['episode']}/keys", headers=h, json=body)
    if r.status_code == 422 and r.json()["error"] == "too_long":
        body["keys"] = codes[: r.json()["ends_after"]]
        r = httpx.post(f"{url}/api/episodes/{ep['episode']}/keys", headers=h, json=body)
    return ep, r


def test_sigkill_loses_only_the_episode_in_play(tmp_path):
    url_db = f"sqlite:///{tmp_path / 'demos.sqlite'}"
    server = Server(url_db, "--fps", "240")
    try:
        digest = httpx.get(server.url + "/api/config").json()["params_digest"]
        tok = httpx.post(server.url + "/api/join",
                         json={"name": "kim", "consent": True}).json()["token"]
        h = {"Authorization": f"Bearer {tok}"}
        done = [play(server.url, h, digest, [2] * 25)[0]["episode"] for _ in range(2)]
        ep, r = play(server.url, h, digest, [8] * 5)  # in play when killed
        assert r.status_code == 200 and not r.json()["done"]
        server.stop(kill=True)
    finally:
        server.stop(kill=True)
    server = Server(url_db, "--fps", "240")
    try:
        assert httpx.get(server.url + "/api/me", headers=h).json()["progress"]["episodes"] == 2
        body = {"layout_seed": ep["layout_seed"], "params_digest": digest, "start": 5,
                "keys": [8]}
        r = httpx.post(f"{server.url}/api/episodes/{ep['episode']}/keys", headers=h, json=body)
        assert r.status_code == 409 and r.json()["error"] == "not_in_play"
        nxt, r = play(server.url, h, digest, [1] * 25)
        assert r.status_code == 200 and r.json()["done"]
        assert nxt["layout_index"] == 3  # the sequence goes on
    finally:
        server.stop()
    engine = db.make_engine(url_db)
    with engine.connect() as conn:
        got = [(r.id, r.status) for r in conn.execute(
            sa.select(db.episodes.c.id, db.episodes.c.status).order_by(db.episodes.c.id))]
    assert got == [(done[0], "finished"), (done[1], "finished"), (ep["episode"], "abandoned"),
                   (nxt["episode"], "finished")]


def test_fifty_players_at_once_lose_nothing(tmp_path):
    url_db = f"sqlite:///{tmp_path / 'load.sqlite'}"
    server = Server(url_db, "--fps", "10", "--joins-per-second", "100")
    try:
        logs = asyncio.run(run_players(server.url, players=50, seconds=2.0, fps=10))
    finally:
        server.stop()
    out = check_database(url_db, logs)
    assert out["errors"] == 0, out["first_errors"]
    assert out["episodes_acknowledged"] >= 50  # every player finished at least one
    assert out["lost"] == 0 and out["wrong_keys"] == 0
    assert out["episodes_in_database"] == out["episodes_acknowledged"]


def test_a_port_in_use_is_one_error_line_and_nothing_served(tmp_path):
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        out = subprocess.run(
            [sys.executable, "-m", "mixreplay.cli", "serve", "--db",
             f"sqlite:///{tmp_path / 'demos.sqlite'}", "--port", str(port)],
            capture_output=True, text=True, timeout=120)
    assert out.returncode != 0
    assert "serving on" not in out.stdout + out.stderr
    lines = (out.stdout + out.stderr).strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: --port"), lines
    assert str(port) in lines[0]
