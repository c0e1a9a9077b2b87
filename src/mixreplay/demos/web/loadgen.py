"""Simulated players for load tests of `mixreplay serve`: each joins, then plays episodes at
the server's fixed rate as the page does (one key batch in flight at a time, keys held a
few steps), for a given time. `check_database` then compares every episode the server
acknowledged as saved with the database, key for key."""

from __future__ import annotations

import asyncio
import random
import statistics
import time
from dataclasses import dataclass, field

import sqlalchemy as sa

from mixreplay.demos.web import db


@dataclass
class PlayerLog:
    name: str
    latencies: list = field(default_factory=list)  # seconds per key batch
    saved: dict = field(default_factory=dict)  # episode id -> key codes
    errors: list = field(default_factory=list)


async def _player(client, url: str, name: str, fps: float, seconds: float,
                  seed: int) -> PlayerLog:
    log = PlayerLog(name)
    rng = random.Random(seed)
    cfg = (await client.get(url + "/api/config")).json()
    r = await client.post(url + "/api/join", json={"name": name, "consent": True})
    if r.status_code != 200:
        log.errors.append(f"join: {r.status_code} {r.text}")
        return log
    h = {"Authorization": "Bearer " + r.json()["token"]}
    period = 1.0 / fps
    until = time.monotonic() + seconds  # each player plays `seconds` from its arrival
    while time.monotonic() < until:
        ep = (await client.post(url + "/api/episodes", headers=h)).json()
        acked, keys, pending, done, code = 0, [], [], False, 0
        inflight: asyncio.Task | None = None
        inflight_batch: list[int] = []
        next_tick = time.monotonic()

        async def send(batch, start, ep=ep):
            body = {"layout_seed": ep["layout_seed"], "params_digest": cfg["params_digest"],
                    "start": start, "keys": batch}
            t0 = time.perf_counter()
            res = await client.post(f"{url}/api/episodes/{ep['episode']}/keys", headers=h,
                                    json=body)
            log.latencies.append(time.perf_counter() - t0)
            return batch, res

        while not done:
            now = time.monotonic()
            in_air = len(inflight_batch) if inflight is not None else 0
            if acked + len(pending) + in_air < ep["max_steps"] and now >= next_tick:
                if rng.random() < 0.2:
                    code = rng.choice([0, 1, 2, 4, 8, 5, 6, 9, 10])
                pending.append(code)
                next_tick += period
            if inflight is None and pending:
                inflight_batch, pending = pending, []
                inflight = asyncio.ensure_future(send(inflight_batch, acked))
            if inflight is not None and inflight.done():
                batch, res = inflight.result()
                inflight = None
                body = res.json()
                if res.status_code == 200:
                    acked = body["steps"]
                    keys.extend(batch)
                    if body["done"]:
                        log.saved[ep["episode"]] = keys
                        done = True
                elif body.get("error") == "too_long" and body.get("ends_after"):
                    pending = batch[: body["ends_after"]]
                elif res.status_code == 429:
                    pending = batch + pending
                else:
                    log.errors.append(f"keys: {res.status_code} {res.text}")
                    done = True
                continue
            await asyncio.sleep(min(max(0.0, next_tick - time.monotonic()), 0.005)
                                if inflight is None else 0.002)
    return log


async def run_players(url: str, players: int, seconds: float, fps: float) -> list[PlayerLog]:
    """`players` simulated players against `url` for `seconds` (episodes in play finish)."""
    import httpx

    limits = httpx.Limits(max_connections=players * 2, max_keepalive_connections=players * 2)
    async with httpx.AsyncClient(timeout=30, limits=limits) as client:
        tag = int(time.time() * 1000) % 10**8
        return await asyncio.gather(*(
            _player(client, url, f"load-{tag}-{i}", fps, seconds, i) for i in range(players)))


def check_database(db_url: str, logs: list[PlayerLog]) -> dict:
    """Compare what the server acknowledged with the database."""
    engine = db.make_engine(db_url)
    e = db.episodes
    with engine.connect() as conn:
        rows = {r.id: r for r in conn.execute(sa.select(e.c.id, e.c.status, e.c["keys"]))}
    engine.dispose()
    acked = {eid: k for log in logs for eid, k in log.saved.items()}
    lost = [eid for eid in acked if eid not in rows or rows[eid].status != "finished"]
    wrong = [eid for eid in acked if eid in rows and rows[eid].keys is not None
             and rows[eid].keys != ",".join(map(str, acked[eid]))]
    finished = sum(r.status == "finished" for r in rows.values())
    lat = sorted(x for log in logs for x in log.latencies)
    return {
        "players": len(logs), "episodes_acknowledged": len(acked),
        "episodes_in_database": finished, "lost": len(lost), "wrong_keys": len(wrong),
        "errors": sum(len(log.errors) for log in logs),
        "first_errors": [err for log in logs for err in log.errors][:3],
        "key_batches": len(lat), "transitions": sum(len(k) for k in acked.values()),
        "latency_median_ms": 1000 * statistics.median(lat) if lat else float("nan"),
        "latency_p95_ms": 1000 * lat[int(0.95 * (len(lat) - 1))] if lat else float("nan"),
        "latency_max_ms": 1000 * lat[-1] if lat else float("nan"),
    }
