"""`mixreplay serve`'s database layer on a real PostgreSQL server (the `pg_url` fixture of
conftest.py starts one): migrate, play, discard, export, ids past the id column."""

from __future__ import annotations

import warnings

import numpy as np
from _webtools import require_web_extra

require_web_extra()

import sqlalchemy as sa  # noqa: E402

with warnings.catch_warnings():
    warnings.simplefilter("ignore")
    from starlette.testclient import TestClient

from mixreplay.demos.web import db  # noqa: E402
from mixreplay.demos.web.app import create_app  # noqa: E402
from mixreplay.demos.web.export import export_demos  # noqa: E402
from mixreplay.demos.web.game import Game  # noqa: E402
from mixreplay.tasks.obstacle_nav.datasets import load_transitions  # noqa: E402


def test_play_discard_and_export_on_postgresql(pg_url, tmp_path):
    engine = db.make_engine(pg_url)
    assert engine.dialect.name == "postgresql"
    db.migrate(engine)
    db.migrate(engine)  # idempotent
    assert db.current_revision(engine) == "0002"
    game = Game(engine, fps=1000)
    client = TestClient(create_app(game))
    digest = client.get("/api/config").json()["params_digest"]
    name = "o'brien\"); DROP TABLE operators; --"  # stored as a value, never as SQL
    tok = client.post("/api/join", json={"name": name, "consent": True}).json()["token"]
    h = {"Authorization": f"Bearer {tok}"}
    played = []
    for codes in ([2] * 25, [8, 9, 1, 5, 4] * 5, [0] * 25):
        ep = client.post("/api/episodes", headers=h).json()
        body = {"layout_seed": ep["layout_seed"], "params_digest": digest, "start": 0,
                "keys": codes}
        r = client.post(f"/api/episodes/{ep['episode']}/keys", headers=h, json=body)
        if r.status_code == 422:
            body["keys"] = codes[: r.json()["ends_after"]]
            r = client.post(f"/api/episodes/{ep['episode']}/keys", headers=h, json=body)
        assert r.status_code == 200 and r.json()["done"], r.text
        played.append((ep["episode"], body["keys"]))
        assert client.post(f"/api/episodes/{ep['episode']}/keys", headers=h,
                           json=body).status_code == 409
    assert client.post(f"/api/episodes/{played[1][0]}/discard", headers=h).status_code == 200
    with engine.connect() as conn:
        got = list(conn.execute(sa.select(db.episodes.c.id, db.episodes.c.status,
                                          db.episodes.c["keys"]).order_by(db.episodes.c.id)))
        assert conn.execute(sa.select(db.operators.c.name)).scalar_one() == name
    assert [(r.id, r.status, r.keys) for r in got] == [
        (e, s, ",".join(map(str, k))) for (e, k), s in zip(
            played, ["finished", "discarded", "finished"], strict=True)]
    out = export_demos(engine, "mixreplay/web-pg-v0", data_dir=tmp_path)
    tr, meta = load_transitions("mixreplay/web-pg-v0", data_dir=tmp_path)
    assert out["episodes"] == 2 and len(tr.reward) == len(played[0][1]) + len(played[2][1])
    assert [i["db_episode"] for i in meta["episodes"]] == [played[0][0], played[2][0]]
    assert np.isfinite(np.asarray(tr.obs)).all()
    engine.dispose()


def test_episode_ids_past_int32_are_404_on_postgresql(pg_url):
    engine = db.make_engine(pg_url)
    db.migrate(engine)
    client = TestClient(create_app(Game(engine, fps=1000)))
    tok = client.post("/api/join", json={"name": "big-ids", "consent": True}).json()["token"]
    h = {"Authorization": f"Bearer {tok}"}
    body = {"layout_seed": 0, "params_digest": "0" * 64, "start": 0, "keys": [0]}
    for ep in (2**31 - 1, 2**31, 999_999_999_999):
        for action in ("keys", "restart", "discard"):
            r = client.post(f"/api/episodes/{ep}/{action}", json=body, headers=h)
            assert (r.status_code, r.json()["error"]) == (404, "unknown_episode"), r.text
    engine.dispose()
