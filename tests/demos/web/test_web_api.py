"""The JSON API of `mixreplay serve` in process (Starlette's test client, a real SQLite
file): play, restart, discard, the database holding exactly what the server computed,
bad input refused with a 4xx and nothing stored, and the export to Minari."""

from __future__ import annotations

import json
import random
import secrets
import warnings

import numpy as np
import pytest
from _webtools import require_web_extra

require_web_extra()

import jax  # noqa: E402
import minari  # noqa: E402
import sqlalchemy as sa  # noqa: E402

with warnings.catch_warnings():  # starlette prefers httpx2 now; httpx still works
    warnings.simplefilter("ignore")
    from starlette.testclient import TestClient

from mixreplay.cli import main as cli_main  # noqa: E402
from mixreplay.data.transition import SOURCE_DEMO  # noqa: E402
from mixreplay.demos.keyboard import layout_seeds  # noqa: E402
from mixreplay.demos.web import db  # noqa: E402
from mixreplay.demos.web.app import Limits, create_app  # noqa: E402
from mixreplay.demos.web.export import export_demos  # noqa: E402
from mixreplay.demos.web.game import Game, key_action  # noqa: E402
from mixreplay.env import core  # noqa: E402
from mixreplay.env.core import EnvParams  # noqa: E402
from mixreplay.tasks.obstacle_nav.datasets import DatasetError, dataset_metadata, load_transitions  # noqa: E402

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")


class Clock:
    def __init__(self):
        self.t = 1000.0

    def __call__(self):
        return self.t


@pytest.fixture
def setup(tmp_path):
    engine = db.make_engine(str(tmp_path / "demos.sqlite"))
    db.migrate(engine)
    clock = Clock()
    game = Game(engine, fps=10, clock=clock, sequence_seeds=random.Random(0))
    client = TestClient(create_app(game, Limits(ip_burst=50), clock=clock))
    return engine, game, client, clock


class Player:
    def __init__(self, client, name, clock):
        self.client, self.clock = client, clock
        cfg = client.get("/api/config").json()
        self.digest = cfg["params_digest"]
        r = client.post("/api/join", json={"name": name, "consent": True})
        assert r.status_code == 200, r.text
        self.token = r.json()["token"]
        self.h = {"Authorization": f"Bearer {self.token}"}

    def new(self):
        r = self.client.post("/api/episodes", headers=self.h)
        assert r.status_code == 200, r.text
        return r.json()

    def keys(self, ep, start, keys, **over):
        body = {"layout_seed": ep["layout_seed"], "params_digest": self.digest,
                "start": start, "keys": keys, **over}
        self.clock.t += len(keys) / 10
        return self.client.post(f"/api/episodes/{ep['episode']}/keys", headers=self.h,
                                json=body)

    def play(self, codes):
        """Play codes (one batch per 5) until the episode ends; returns (episode, last answer)."""
        ep = self.new()
        start, out = 0, None
        for i in range(0, len(codes), 5):
            r = self.keys(ep, start, codes[i:i + 5])
            if r.status_code == 422 and r.json()["error"] == "too_long":
                r = self.keys(ep, start, codes[i:i + r.json()["ends_after"]])
            assert r.status_code == 200, r.text
            out = r.json()
            start = out["steps"]
            if out["done"]:
                break
        return ep, out


def rows(engine):
    with engine.connect() as conn:
        return list(conn.execute(sa.select(db.episodes).order_by(db.episodes.c.id)))


def replay(layout_seed, codes, params=EnvParams()):  # noqa: B008 (immutable)
    """Independent replay (core.step, jitted here) of key codes from a layout seed."""
    step = jax.jit(lambda st, a: core.step(None, st, a, params))
    obs, st = core.reset_to_seed(layout_seed, params)
    out = [np.asarray(obs)]
    rewards, terms, truncs = [], [], []
    for c in codes:
        obs, st, r, te, tr, _ = step(st, key_action(c))
        out.append(np.asarray(obs))
        rewards.append(float(r))
        terms.append(bool(te))
        truncs.append(bool(tr))
    return np.stack(out), np.asarray(rewards), np.asarray(terms), np.asarray(truncs)


def test_schema_of_the_migration_is_the_one_queries_use(setup):
    engine = setup[0]
    assert db.current_revision(engine) == "0002"
    inspector = sa.inspect(engine)
    for table in db.TABLES:
        cols = {c["name"] for c in inspector.get_columns(table.name)}
        assert cols == set(table.c.keys()), table.name


def test_play_restart_discard_and_the_database_holds_what_the_server_computed(setup):
    engine, game, client, clock = setup
    alice = Player(client, "alice", clock)
    bob = Player(client, "bob", clock)
    ep1, out1 = alice.play([2] * 25)  # right for a whole episode
    assert out1["done"] and out1["progress"]["episodes"] == 1
    # restart drops the steps, same layout
    ep2 = alice.new()
    assert alice.keys(ep2, 0, [8, 8, 8]).status_code == 200
    r = client.post(f"/api/episodes/{ep2['episode']}/restart", headers=alice.h)
    assert r.status_code == 200 and r.json()["steps"] == 0
    assert r.json()["layout_seed"] == ep2["layout_seed"]
    codes2 = [8, 10, 10, 9, 4] * 5
    last = None
    for i in range(0, 25, 5):
        last = alice.keys(ep2, i, codes2[i:i + 5])
        if last.status_code == 422:
            last = alice.keys(ep2, i, codes2[i:i + last.json()["ends_after"]])
        if last.json().get("done"):
            break
    assert last.json()["done"]
    ep3, _ = bob.play([1] * 25)
    # layouts: each operator's own seeded sequence, in order
    seq = {o.name: o.sequence_seed for o in game._operators.values()}
    assert ep1["layout_seed"] == int(layout_seeds(seq["alice"], 0, 1)[0])
    assert ep2["layout_seed"] == int(layout_seeds(seq["alice"], 1, 1)[0])
    assert ep3["layout_seed"] == int(layout_seeds(seq["bob"], 0, 1)[0])
    # bob may not discard alice's episode; alice may
    assert client.post(f"/api/episodes/{ep1['episode']}/discard", headers=bob.h).status_code == 403
    r = client.post(f"/api/episodes/{ep1['episode']}/discard", headers=alice.h)
    assert r.status_code == 200 and r.json()["progress"]["episodes"] == 1
    assert client.post(f"/api/episodes/{ep1['episode']}/discard",
                       headers=alice.h).status_code == 409
    got = rows(engine)
    assert [(r.id, r.status) for r in got] == [
        (ep1["episode"], "discarded"), (ep2["episode"], "finished"), (ep3["episode"], "finished")]
    for row in got:
        codes = [int(c) for c in row.keys.split(",")]
        t = row.steps
        assert len(codes) == t
        obs, rew, term, trunc = replay(row.layout_seed, codes)
        np.testing.assert_allclose(db.from_blob(row.obs, "float32", (t + 1, 22)), obs, atol=1e-5)
        np.testing.assert_allclose(db.from_blob(row.rewards, "float32", (t,)), rew, atol=1e-5)
        assert np.array_equal(db.from_blob(row.terminations, "bool", (t,)), term)
        assert np.array_equal(db.from_blob(row.truncations, "bool", (t,)), trunc)
        acts = db.from_blob(row.actions, "float32", (t, 5))
        assert np.array_equal(acts, np.stack([key_action(c) for c in codes]))
        assert row.success == bool(term[-1]) and (term[-1] or trunc[-1])
    assert [int(c) for c in got[2].keys.split(",")] == [1] * got[2].steps


def test_bad_input_is_a_4xx_and_stores_nothing(setup):
    engine, game, client, clock = setup
    alice = Player(client, "alice", clock)
    mallory = Player(client, "mallory", clock)
    ep = alice.new()
    url = f"/api/episodes/{ep['episode']}/keys"
    good = {"layout_seed": ep["layout_seed"], "params_digest": alice.digest, "start": 0,
            "keys": [0]}
    cases = [
        (400, "bad_json", dict(content=b"{not json", headers=alice.h)),
        (413, "too_large", dict(content=b"[" + b"1," * 5000 + b"1]", headers=alice.h)),
        (422, "bad_body", dict(json=[1, 2], headers=alice.h)),
        (422, "bad_body", dict(json={**good, "obs": [0.0] * 22}, headers=alice.h)),
        (422, "unknown_seed", dict(json={**good, "layout_seed": 12345}, headers=alice.h)),
        (422, "wrong_digest", dict(json={**good, "params_digest": "0" * 64}, headers=alice.h)),
        (422, "bad_keys", dict(json={**good, "keys": [16]}, headers=alice.h)),
        (422, "bad_keys", dict(json={**good, "keys": ["L"]}, headers=alice.h)),
        (422, "bad_keys", dict(json={**good, "keys": []}, headers=alice.h)),
        (422, "too_long", dict(json={**good, "keys": [0] * 26}, headers=alice.h)),
        (409, "out_of_order", dict(json={**good, "start": 3}, headers=alice.h)),
        (401, "no_token", dict(json=good)),
        (401, "bad_token", dict(json=good, headers={"Authorization": "Bearer nope"})),
        (403, "not_yours", dict(json=good, headers=mallory.h)),
    ]
    for status, code, kwargs in cases:
        r = client.post(url, **kwargs)
        assert (r.status_code, r.json()["error"]) == (status, code), (code, r.text)
        assert r.json()["detail"]
    assert game._in_play[ep["episode"]].keys == []  # nothing taken
    for path in ("/api/episodes/99999/keys", "/api/episodes/x1/keys"):
        assert client.post(path, json=good, headers=alice.h).status_code == 404
    # too fast: 25 steps at once, no time passed since the first batch
    assert alice.keys(ep, 0, [0]).status_code == 200
    clock.t -= 0.1
    r = client.post(url, json={**good, "start": 1, "keys": [0] * 20}, headers=alice.h)
    assert r.status_code == 429 and r.json()["error"] == "too_fast"
    # keys past the episode's end
    clock.t += 10
    r = client.post(url, json={**good, "start": 1, "keys": [0] * 25}, headers=alice.h)
    assert r.status_code == 422 and r.json()["error"] == "too_long"
    r = client.post(url, json={**good, "start": 1, "keys": [0] * 24}, headers=alice.h)
    assert r.status_code == 200 and r.json()["done"]
    # a finished episode takes no more keys, whoever sends them
    r = client.post(url, json={**good, "start": 0}, headers=alice.h)
    assert r.status_code == 409 and r.json()["error"] == "episode_finished"
    # joining: names and consent
    assert client.post("/api/join", json={"name": "alice", "consent": True}).status_code == 409
    assert client.post("/api/join", json={"name": "eve", "consent": False}).status_code == 422
    assert client.post("/api/join", json={"name": "  ", "consent": True}).status_code == 422
    assert client.post("/api/join", json={"name": "x" * 65, "consent": True}).status_code == 422
    assert [(r.status, r.steps) for r in rows(engine)] == [("finished", 25)]
    with engine.connect() as conn:
        names = conn.execute(sa.select(db.operators.c.name)).scalars().all()
    assert sorted(names) == ["alice", "mallory"]
    assert client.get("/api/config").status_code == 200  # still serving


def test_floods_from_one_client_get_429_and_others_are_served(setup):
    engine, game, client, clock = setup
    alice = Player(client, "alice", clock)
    bob = Player(client, "bob", clock)
    codes = [client.get("/api/me", headers=alice.h).status_code for _ in range(120)]
    assert codes[:80] == [200] * 80 and codes[80:] == [429] * 40  # no time passes
    assert client.get("/api/me", headers=bob.h).status_code == 200
    joins = [client.post("/api/join", json={"name": f"bot{i}", "consent": True}).status_code
             for i in range(60)]
    assert joins[:48] == [200] * 48 and joins[48:] == [429] * 12  # 2 joins made above
    assert client.get("/api/me", headers=bob.h).status_code == 200
    clock.t += 1.0  # the buckets refill with time
    assert client.get("/api/me", headers=alice.h).status_code == 200


def test_export_writes_the_dataset_record_writes(setup, tmp_path, monkeypatch):
    engine, game, client, clock = setup
    alice = Player(client, "alice", clock)
    bob = Player(client, "bob", clock)
    ep_a, _ = alice.play([2] * 25)
    ep_b, _ = bob.play([1, 1, 4, 4, 0] * 5)
    ep_c, _ = alice.play([8] * 25)
    client.post(f"/api/episodes/{ep_c['episode']}/discard", headers=alice.h)
    data_dir = tmp_path / "data"
    out = export_demos(engine, "mixreplay/web-all-v0", data_dir=data_dir)
    assert out["episodes"] == 2
    tr, meta = load_transitions("mixreplay/web-all-v0", data_dir=data_dir)
    got = rows(engine)
    finished = [r for r in got if r.status == "finished"]
    assert len(tr.reward) == sum(r.steps for r in finished)
    assert np.all(np.asarray(tr.source) == SOURCE_DEMO)
    ds_meta = dataset_metadata("mixreplay/web-all-v0", data_dir=data_dir)
    assert ds_meta["source"] == "human" and sorted(ds_meta["operators"]) == ["alice", "bob"]
    assert ds_meta["env_params"] == EnvParams().to_dict()
    infos = meta["episodes"]
    assert [(i["operator"], i["layout_seed"]) for i in infos] == [
        ("alice", ep_a["layout_seed"]), ("bob", ep_b["layout_seed"])]
    first = finished[0]
    np.testing.assert_array_equal(
        np.asarray(tr.obs[: first.steps]),
        db.from_blob(first.obs, "float32", (first.steps + 1, 22))[:-1])
    # minari itself opens it
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(data_dir))  # this test's only
    ds = minari.load_dataset("mixreplay/web-all-v0")
    assert ds.total_episodes == 2
    # one operator only, through the CLI; a second export to the same id is refused
    db_file = engine.url.database
    assert cli_main(["export-demos", "--db", db_file, "--dataset", "mixreplay/web-bob-v0",
                     "--operator", "bob", "--data-dir", str(data_dir)]) == 0
    assert dataset_metadata("mixreplay/web-bob-v0", data_dir=data_dir)["operators"] == ["bob"]
    assert cli_main(["export-demos", "--db", db_file, "--dataset", "mixreplay/web-bob-v0",
                     "--data-dir", str(data_dir)]) == 2
    assert cli_main(["export-demos", "--db", db_file, "--dataset", "mixreplay/web-x-v0",
                     "--operator", "nobody", "--data-dir", str(data_dir)]) == 2
    assert cli_main(["export-demos", "--db", str(tmp_path / "none.sqlite"), "--dataset",
                     "mixreplay/web-y-v0", "--data-dir", str(data_dir)]) == 2
    with pytest.raises(DatasetError, match="other environment parameters"):
        export_demos(engine, "mixreplay/web-z-v0", data_dir=data_dir,
                     params=EnvParams(max_steps=30))
    assert json.loads((data_dir / "mixreplay/web-all-v0/data/metadata.json").read_text())


def test_json_nested_past_the_parser_depth_is_a_400(setup):
    engine, game, client, clock = setup
    alice = Player(client, "alice", clock)
    ep = alice.new()
    deep = b"[" * 1500 + b"]" * 1500  # under the 4 KiB limit, deeper than json can parse
    assert len(deep) < Limits().max_body
    r = client.post(f"/api/episodes/{ep['episode']}/keys", content=deep, headers=alice.h)
    assert (r.status_code, r.json()["error"]) == (400, "bad_json"), r.text
    assert client.get("/api/me", headers=alice.h).status_code == 200


def test_episode_ids_past_the_id_column_are_404(setup):
    engine, game, client, clock = setup
    alice = Player(client, "alice", clock)
    body = {"layout_seed": 0, "params_digest": "0" * 64, "start": 0, "keys": [0]}
    for ep in (2**31, 2**40, 999_999_999_999):
        for action in ("keys", "restart", "discard"):
            r = client.post(f"/api/episodes/{ep}/{action}", json=body, headers=alice.h)
            assert (r.status_code, r.json()["error"]) == (404, "unknown_episode"), r.text


def test_made_up_tokens_spend_the_address_allowance_before_any_lookup(setup):
    engine, game, client, clock = setup
    alice = Player(client, "alice", clock)  # joined: her token is known, no lookup needed
    lookups = []

    @sa.event.listens_for(engine, "before_cursor_execute")
    def count(conn, cursor, statement, parameters, context, executemany):  # noqa: ANN001
        if "token_sha256" in statement:
            lookups.append(statement)

    codes = [client.get("/api/me", headers={"Authorization":
                                            f"Bearer {secrets.token_urlsafe(32)}"}).status_code
             for _ in range(300)]
    sa.event.remove(engine, "before_cursor_execute", count)
    burst = 50 - 1  # the setup's address burst, less alice's join
    assert codes[:burst] == [401] * burst and codes[burst:] == [429] * (300 - burst)
    assert len(lookups) == burst  # one lookup per allowed request, none for the refused
    assert client.get("/api/me", headers=alice.h).status_code == 200  # alice still served


def test_a_batch_racing_another_servers_batch_gets_a_409_and_stores_one(setup):
    """Two Games on one database stand for two servers: while one replays a batch, the
    other stores a batch of the same episode; the first's write finds the row changed."""
    engine, game, client, clock = setup
    alice = Player(client, "alice", clock)
    ep = alice.new()
    other = Game(engine, fps=10, clock=clock)
    op = other.operator(alice.token)
    body = {"layout_seed": ep["layout_seed"], "params_digest": alice.digest, "start": 0}
    replay_steps = game._steps

    def steps_while_the_other_server_stores(state, codes):
        out = replay_steps(state, codes)
        assert other.submit_keys(op, ep["episode"], {**body, "keys": [8, 8]})["steps"] == 2
        return out

    game._steps = steps_while_the_other_server_stores
    r = client.post(f"/api/episodes/{ep['episode']}/keys", headers=alice.h,
                    json={**body, "keys": [2]})
    game._steps = replay_steps
    assert (r.status_code, r.json()["error"], r.json()["steps"]) == (409, "out_of_order", 2)
    (row,) = rows(engine)
    assert (row.status, row.keys, row.steps) == ("open", "8,8", 2)
    r = alice.keys(ep, 2, [2])  # this server now replays the other's keys and goes on
    assert r.status_code == 200 and r.json()["steps"] == 3
    assert rows(engine)[0].keys == "8,8,2"
