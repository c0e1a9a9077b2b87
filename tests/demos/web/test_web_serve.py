"""`mixreplay serve` as a process: a server killed with SIGKILL loses nothing it
acknowledged (tokens, finished episodes and the steps of the episode in play survive a
restart), a short load test (50 simulated players at once for a few seconds, nothing
acknowledged is lost), a port in use, and slow clients."""

from __future__ import annotations

import asyncio
import socket
import subprocess
import sys
import time

import httpx
import sqlalchemy as sa
from _webtools import Server, join_standing_still, require_web_extra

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


def test_sigkill_loses_nothing_acknowledged_and_the_episode_in_play_goes_on(tmp_path):
    url_db = f"sqlite:///{tmp_path / 'demos.sqlite'}"
    server = Server(url_db, "--fps", "240")
    try:
        digest = httpx.get(server.url + "/api/config").json()["params_digest"]
        _, tok = join_standing_still(server.url, url_db, "kim", layouts=3, steps=5)
        h = {"Authorization": f"Bearer {tok}"}
        done = [play(server.url, h, digest, [2] * 25)[0]["episode"] for _ in range(2)]
        # in play when killed: five no-op steps, which do not end this layout's episode
        ep, r = play(server.url, h, digest, [0] * 5)
        assert r.status_code == 200 and not r.json()["done"]
        server.stop(kill=True)
    finally:
        server.stop(kill=True)
    server = Server(url_db, "--fps", "240")
    try:
        assert httpx.get(server.url + "/api/me", headers=h).json()["progress"]["episodes"] == 2
        body = {"layout_seed": ep["layout_seed"], "params_digest": digest, "start": 5,
                "keys": [8] * 20}
        r = httpx.post(f"{server.url}/api/episodes/{ep['episode']}/keys", headers=h, json=body)
        if r.status_code == 422 and r.json()["error"] == "too_long":
            body["keys"] = body["keys"][: r.json()["ends_after"]]
            r = httpx.post(f"{server.url}/api/episodes/{ep['episode']}/keys", headers=h,
                           json=body)
        assert r.status_code == 200 and r.json()["done"], r.text  # its 5 steps were kept
        assert r.json()["steps"] == 5 + len(body["keys"])
        nxt, r = play(server.url, h, digest, [1] * 25)
        assert r.status_code == 200 and r.json()["done"]
        assert nxt["layout_index"] == 3  # the sequence goes on
    finally:
        server.stop()
    engine = db.make_engine(url_db)
    with engine.connect() as conn:
        got = [(r.id, r.status) for r in conn.execute(
            sa.select(db.episodes.c.id, db.episodes.c.status).order_by(db.episodes.c.id))]
    assert got == [(done[0], "finished"), (done[1], "finished"), (ep["episode"], "finished"),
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


def _open_slow(port: int) -> socket.socket:
    s = socket.create_connection(("127.0.0.1", port), timeout=2)
    s.settimeout(None)  # blocking, so that MSG_DONTWAIT probes without waiting
    s.sendall(b"GET /api/config HTTP/1.1\r\nHost: 127.0.0.1\r\n")
    return s


def _closed_by_server(s: socket.socket) -> bool:
    try:
        return s.recv(65536, socket.MSG_DONTWAIT) == b""
    except BlockingIOError:
        return False
    except OSError:  # reset
        return True


def test_slow_clients_are_dropped_while_a_player_is_served(tmp_path):
    """60 connections from one address each send a header line every second and never
    finish their request: past 20 per address they are closed at once, the rest when
    their 3 s to send a request run out (as is one sending its body a byte a second),
    while a player on another address plays."""
    server = Server(f"sqlite:///{tmp_path / 'slow.sqlite'}", "--fps", "240",
                    "--request-timeout", "3", "--connections-per-address", "20")
    slow: list[socket.socket] = []
    try:
        port = server.port
        slow = [_open_slow(port) for _ in range(60)]
        body_slow = socket.create_connection(("127.0.0.1", port), timeout=2,
                                             source_address=("127.0.0.3", 0))
        body_slow.settimeout(None)
        body_slow.sendall(b"POST /api/join HTTP/1.1\r\nHost: x\r\nContent-Length: 100\r\n"
                          b"Content-Type: application/json\r\n\r\n{")
        slow.append(body_slow)  # its head is complete, its body comes a byte a second
        player = httpx.Client(base_url=server.url, timeout=5,
                              transport=httpx.HTTPTransport(local_address="127.0.0.2"))
        digest = player.get("/api/config").json()["params_digest"]
        tok = player.post("/api/join", json={"name": "pat", "consent": True}).json()["token"]
        h = {"Authorization": f"Bearer {tok}"}
        t0 = time.monotonic()
        open_after: dict[float, int] = {}
        answers, slowest = [], 0.0
        while time.monotonic() - t0 < 6.0:
            for s in slow:  # one more header line each, as a slow client does
                if not _closed_by_server(s):
                    try:
                        s.sendall(b" " if s is body_slow else b"X-Slow: 1\r\n")
                    except OSError:
                        pass
            open_after[round(time.monotonic() - t0, 1)] = sum(
                not _closed_by_server(s) for s in slow)
            for _ in range(5):  # the player meanwhile: an episode and its progress
                t = time.perf_counter()
                ep = player.post("/api/episodes", headers=h).json()
                r = player.post(f"/api/episodes/{ep['episode']}/keys", headers=h, json={
                    "layout_seed": ep["layout_seed"], "params_digest": digest, "start": 0,
                    "keys": [2]})
                answers += [r.status_code, player.get("/api/me", headers=h).status_code]
                slowest = max(slowest, time.perf_counter() - t)
            time.sleep(1.0)
        player.close()
        oversized = socket.create_connection(("127.0.0.1", port), timeout=5)
        oversized.sendall(b"GET / HTTP/1.1\r\nHost: x\r\nX-Big: " + b"a" * 12000)
        head = oversized.recv(100)
        oversized.close()
    finally:
        for s in slow:
            s.close()
        server.stop()
    assert answers and set(answers) == {200}, answers
    assert slowest < 1.0, slowest
    first = min(open_after)
    assert open_after[first] <= 21, open_after  # past the per-address limit: closed at once
    assert all(n == 0 for t, n in open_after.items() if t >= 4.5), open_after
    assert head.startswith(b"HTTP/1.1 400"), head  # a request head past 8 KiB
