"""Two `mixreplay serve` processes on one database (SQLite and PostgreSQL), as behind a
proxy that sends each request to either: an operator's episode is continued, restarted,
finished and discarded across them, each server seeing what the other did, and the
database holds the episode the keys make."""

from __future__ import annotations

import httpx
import jax
import numpy as np
import pytest
import sqlalchemy as sa
from _webtools import Server, join_standing_still, require_web_extra

require_web_extra()

from mixreplay.demos.web import db  # noqa: E402
from mixreplay.demos.web.game import key_action  # noqa: E402
from mixreplay.env import core  # noqa: E402
from mixreplay.env.core import EnvParams  # noqa: E402


@pytest.fixture(params=["sqlite", "postgresql"])
def db_url(request, tmp_path):
    if request.param == "sqlite":
        return f"sqlite:///{tmp_path / 'shared.sqlite'}"
    return request.getfixturevalue("pg_url")


def test_two_servers_on_one_database_serve_the_same_operator(db_url):
    a = Server(db_url, "--fps", "240")
    b = Server(db_url, "--fps", "240")
    try:
        digest = httpx.get(a.url + "/api/config").json()["params_digest"]
        name, tok = join_standing_still(a.url, db_url, "two-servers", layouts=2, steps=6)
        h = {"Authorization": f"Bearer {tok}"}

        def new(server):
            r = httpx.post(server.url + "/api/episodes", headers=h)
            assert r.status_code == 200, r.text
            return r.json()

        def keys(server, ep, start, codes):
            return httpx.post(f"{server.url}/api/episodes/{ep['episode']}/keys", headers=h,
                              json={"layout_seed": ep["layout_seed"], "params_digest": digest,
                                    "start": start, "keys": codes})

        # No-op keys (code 0) until the episode is played out below: the operator's layouts
        # are ones where standing still does not reach the goal, so the step counts do not
        # depend on the layout drawn.
        ep1 = new(a)
        r = keys(a, ep1, 0, [0, 0, 0])
        assert r.status_code == 200, r.text
        r = keys(b, ep1, 3, [0, 0])  # b continues what a accepted
        assert r.status_code == 200 and r.json()["steps"] == 5, r.text
        r = keys(a, ep1, 5, [0])  # a sees b's steps
        assert r.status_code == 200 and r.json()["steps"] == 6, r.text
        again = new(b)  # the operator's episode in play starts over, on both servers
        assert (again["episode"], again["steps"]) == (ep1["episode"], 0)
        r = keys(a, ep1, 6, [0])
        assert r.status_code == 409 and r.json()["error"] == "out_of_order", r.text
        assert r.json()["steps"] == 0
        played, done, servers = [], False, [a, b]
        while not done:  # batches of 4 keys, to a and b in turn
            codes = [9, 10, 2, 0]
            r = keys(servers[len(played) // 4 % 2], ep1, len(played), codes)
            if r.status_code == 422 and r.json()["error"] == "too_long":
                codes = codes[: r.json()["ends_after"]]
                r = keys(servers[len(played) // 4 % 2], ep1, len(played), codes)
            assert r.status_code == 200, r.text
            played += codes
            done = r.json()["done"]
        for server in (a, b):  # finished on one server: closed on both
            r = keys(server, ep1, len(played), [0])
            assert r.status_code == 409 and r.json()["error"] == "episode_finished", r.text
        ep2 = new(b)
        assert ep2["episode"] != ep1["episode"] and ep2["layout_index"] == 1
        same = new(a)  # one episode in play per operator, whichever server is asked
        assert (same["episode"], same["layout_index"]) == (ep2["episode"], 1)
        assert keys(b, ep2, 0, [0] * 3).status_code == 200
        r = httpx.post(f"{a.url}/api/episodes/{ep2['episode']}/restart", headers=h)
        assert r.status_code == 200 and r.json()["steps"] == 0
        assert keys(b, ep2, 3, [0]).json()["error"] == "out_of_order"
        r = httpx.post(f"{b.url}/api/episodes/{ep1['episode']}/discard", headers=h)
        assert r.status_code == 200
        r = httpx.post(f"{a.url}/api/episodes/{ep1['episode']}/discard", headers=h)
        assert r.status_code == 409 and r.json()["error"] == "not_finished"
        for server in (a, b):
            assert httpx.get(server.url + "/api/me", headers=h).json()["progress"][
                "episodes"] == 0
    finally:
        a.stop()
        b.stop()
    engine = db.make_engine(db_url)
    e = db.episodes
    with engine.connect() as conn:
        op_id = conn.execute(sa.select(db.operators.c.id).where(
            db.operators.c.name == name)).scalar_one()
        got = list(conn.execute(sa.select(e).where(e.c.operator_id == op_id)
                                .order_by(e.c.id)))
    engine.dispose()
    assert [(r.id, r.status) for r in got] == [(ep1["episode"], "discarded"),
                                                (ep2["episode"], "open")]
    row = got[0]
    assert row.keys == ",".join(map(str, played)) and row.steps == len(played)
    params = EnvParams()
    step = jax.jit(lambda st, act: core.step(None, st, act, params))
    obs, st = core.reset_to_seed(row.layout_seed, params)
    expect = [np.asarray(obs)]
    for c in played:
        obs, st, *_ = step(st, key_action(c))
        expect.append(np.asarray(obs))
    np.testing.assert_allclose(db.from_blob(row.obs, "float32", (len(played) + 1, 22)),
                               np.stack(expect), atol=1e-5)
