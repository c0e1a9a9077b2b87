"""The server side of the browser game: operators, episodes in play, replay through `core.step`.

The browser never sends observations or rewards: it sends key codes (one per step, a
4-bit mask of the direction keys held) with the episode's layout seed and the digest of
the environment parameters. `Game` replays them through the jitted canonical
`core.step` (the very call `mixreplay record` makes) and, when the episode ends,
commits what it computed in one transaction before answering, so every finished episode
is in the database before the browser asks for the next one.

An episode in play is its database row: the keys accepted so far, the time of its first
batch and a revision. Every request reads the row and replays its keys from the
layout (kept in memory only as a cache of that replay, used while the row's keys are
the ones it replayed), and writes back only if the row's revision is still the one it
read. So the server holds no episode state the database does not confirm: several
servers on one database (behind a proxy, SQLite or PostgreSQL) serve the same players,
a change one makes is seen by the others, and a killed server loses nothing it
acknowledged; its episodes in play continue after a restart.

The server also keeps play at the fixed rate: an episode may not hold more steps than
`fps` x the time since its first key batch arrived (plus a second of network jitter).
The clock is the wall clock by default, so that servers sharing a database agree on it.

All methods are synchronous and are called from the event loop one at a time, so no two
requests of one server interleave inside one; requests of different servers are kept
apart by the conditional writes.
"""

from __future__ import annotations

import hashlib
import json
import secrets
import time
from dataclasses import dataclass, field
from typing import Any

import jax
import numpy as np
import sqlalchemy as sa

from mixreplay.demos.keyboard import keys_to_action, layout_seeds
from mixreplay.demos.web import db
from mixreplay.env import core
from mixreplay.env.core import EnvParams

KEY_LEFT, KEY_RIGHT, KEY_DOWN, KEY_UP = 1, 2, 4, 8
"""Bits of a key code: the direction keys held during one step."""
MAX_NAME = 64
RATE_SLACK = 1.25
"""Steps may arrive up to this factor faster than fps (clock drift, bursts)."""
MAX_CACHED = 10_000
"""Replays of episodes in play kept in memory (beyond it the cache starts afresh)."""
DEFAULT_CONSENT = ("I agree that my key presses and my operator name are stored and "
                   "published as part of a demonstration dataset.")


class WebError(Exception):
    """A request the game refuses: HTTP status, a short code and a message naming the field."""

    def __init__(self, status: int, code: str, message: str, **extra: Any):
        super().__init__(message)
        self.status = status
        self.code = code
        self.message = message
        self.extra = extra

    def body(self) -> dict[str, Any]:
        """The JSON error body."""
        return {"error": self.code, "detail": self.message, **self.extra}


def params_digest(params: EnvParams) -> str:
    """sha256 of the canonical JSON of every environment parameter."""
    text = json.dumps(params.to_dict(), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def token_digest(token: str) -> str:
    """What the database keeps of an operator's token (never the token itself)."""
    return hashlib.sha256(token.encode()).hexdigest()


def key_action(code: int) -> np.ndarray:
    """The 5-vector action of a key code (opposite keys cancel, none is the no-op)."""
    ax = bool(code & KEY_RIGHT) - bool(code & KEY_LEFT)
    ay = bool(code & KEY_UP) - bool(code & KEY_DOWN)
    return keys_to_action(ax, ay)


def state_json(state: Any) -> dict[str, Any]:
    """The parts of an EnvState the page draws."""
    return {
        "agent": np.asarray(state.agent_pos, np.float64).tolist(),
        "vel": np.asarray(state.agent_vel, np.float64).tolist(),
        "goal": np.asarray(state.goal_pos, np.float64).tolist(),
        "obstacles": np.asarray(state.obstacle_pos, np.float64).tolist(),
        "time": int(state.time),
    }


@dataclass
class Operator:
    id: int
    name: str
    sequence_seed: int


@dataclass
class InPlay:
    """An episode in play as its row's keys leave it: the replayed state and what the
    replay computed, per step."""

    episode_id: int
    operator_id: int
    layout_index: int
    layout_seed: int
    start_state: Any
    start_obs: np.ndarray
    state: Any = None
    obs: list = field(default_factory=list)
    actions: list = field(default_factory=list)
    rewards: list = field(default_factory=list)
    terminations: list = field(default_factory=list)
    truncations: list = field(default_factory=list)
    keys: list = field(default_factory=list)

    def reset(self) -> None:
        self.state = self.start_state
        self.obs = [self.start_obs]
        self.actions, self.rewards, self.terminations, self.truncations = [], [], [], []
        self.keys = []

    def extend(self, computed: list, codes: list[int], state: Any) -> None:
        """Append the steps `computed` from `codes`, ending in `state`."""
        self.state = state
        for (o, a, r, t, u), code in zip(computed, codes, strict=True):
            self.obs.append(o)
            self.actions.append(a)
            self.rewards.append(r)
            self.terminations.append(t)
            self.truncations.append(u)
            self.keys.append(int(code))


class Game:
    """Operators and episodes over one database; every method is one request's work."""

    def __init__(self, engine: sa.Engine, *, params: EnvParams | None = None,
                 fps: float = 10.0, target: int = 100_000, consent: str = DEFAULT_CONSENT,
                 clock=time.time, sequence_seeds=None):
        self.engine = engine
        self.params = params if params is not None else EnvParams()
        self.fps = float(fps)
        self.target = int(target)
        self.consent = consent
        self.digest = params_digest(self.params)
        self.clock = clock
        # where operators' layout-sequence seeds come from (tests pass a seeded Random)
        self._seeds = sequence_seeds
        hashable = EnvParams.from_dict(self.params.to_dict())
        self._reset = jax.jit(lambda s: core.reset_to_seed(s, hashable))
        self._step = jax.jit(lambda st, a: core.step(jax.random.PRNGKey(0), st, a, hashable))
        self._operators: dict[str, Operator] = {}  # token digest -> operator (immutable)
        self._in_play: dict[int, InPlay] = {}  # episode id -> replay of its row's keys

    def warm_up(self) -> None:
        """Compile the reset and the step once, before the first player arrives."""
        _, st = self._reset(np.int32(0))
        self._step(st, key_action(0))

    # -- operators

    def join(self, name: Any, consent: Any) -> tuple[str, Operator]:
        """A new operator named `name` (unique); returns its secret token."""
        if not isinstance(name, str) or not name.strip():
            raise WebError(422, "bad_name", "name: give a non-empty string")
        name = " ".join(name.split())
        if len(name) > MAX_NAME or not name.isprintable():
            raise WebError(422, "bad_name", f"name: at most {MAX_NAME} printable characters")
        if consent is not True:
            raise WebError(422, "no_consent", "consent: must be true (tick the consent box)")
        token = secrets.token_urlsafe(32)
        seed = (self._seeds.randrange(2**31 - 1) if self._seeds is not None
                else secrets.randbelow(2**31 - 1))
        with self.engine.begin() as conn:
            taken = conn.execute(sa.select(db.operators.c.id)
                                 .where(db.operators.c.name == name)).first()
            if taken is not None:
                raise WebError(409, "name_taken",
                               f"name: {name!r} is taken; choose another, or come back "
                               "from the browser that joined with it")
            try:
                op_id = conn.execute(db.operators.insert().values(
                    name=name, token_sha256=token_digest(token), sequence_seed=seed,
                    next_layout_index=0, consent=self.consent, created_at=time.time(),
                )).inserted_primary_key[0]
            except sa.exc.IntegrityError:
                raise WebError(409, "name_taken", f"name: {name!r} is taken") from None
        op = Operator(int(op_id), name, seed)
        self._operators[token_digest(token)] = op
        return token, op

    def known_operator(self, token: str) -> Operator | None:
        """The operator owning `token` if this server has seen it (no database query)."""
        return self._operators.get(token_digest(token))

    def operator(self, token: str | None) -> Operator:
        """The operator owning `token` (looked up in the database if not seen), or a 401."""
        if not token:
            raise WebError(401, "no_token", "Authorization: send 'Bearer <token>' from /api/join")
        digest = token_digest(token)
        op = self._operators.get(digest)
        if op is None:
            with self.engine.connect() as conn:
                row = conn.execute(sa.select(db.operators.c.id, db.operators.c.name,
                                             db.operators.c.sequence_seed)
                                   .where(db.operators.c.token_sha256 == digest)).first()
            if row is None:
                raise WebError(401, "bad_token", "Authorization: unknown token; join again")
            op = Operator(int(row.id), row.name, int(row.sequence_seed))
            self._operators[digest] = op
        return op

    def config(self) -> dict[str, Any]:
        """What the page needs to play: rate, parameters and their digest, consent text."""
        return {"fps": self.fps, "params": self.params.to_dict(),
                "params_digest": self.digest, "target": self.target, "consent": self.consent}

    def progress(self, op: Operator) -> dict[str, Any]:
        """Saved episodes, transitions and successes of `op`, and transitions of everyone."""
        e = db.episodes
        with self.engine.connect() as conn:
            mine = conn.execute(
                sa.select(sa.func.count(), sa.func.coalesce(sa.func.sum(e.c.steps), 0),
                          sa.func.coalesce(sa.func.sum(sa.cast(e.c.success, sa.Integer)), 0))
                .where(e.c.operator_id == op.id, e.c.status == "finished")).one()
            total = conn.execute(sa.select(sa.func.coalesce(sa.func.sum(e.c.steps), 0))
                                 .where(e.c.status == "finished")).scalar_one()
        return {"operator": op.name, "episodes": int(mine[0]), "transitions": int(mine[1]),
                "successes": int(mine[2]), "all_transitions": int(total),
                "target": self.target}


    # -- episodes

    def new_episode(self, op: Operator) -> InPlay:
        """The operator's next layout; an episode of theirs in play (on any server sharing
        the database) is started over instead."""
        e = db.episodes
        with self.engine.begin() as conn:
            open_ids = conn.execute(
                sa.select(e.c.id).where(e.c.operator_id == op.id, e.c.status == "open")
                .order_by(e.c.id.desc())).scalars().all()
            if len(open_ids) > 1:  # only concurrent starts leave two: keep the newest
                conn.execute(e.update().where(e.c.id.in_(open_ids[1:]), e.c.status == "open")
                             .values(status="abandoned"))
            if open_ids and self._start_over(conn, open_ids[0]):
                return self._replay(self._row(conn, open_ids[0]))
            index = conn.execute(sa.select(db.operators.c.next_layout_index)
                                 .where(db.operators.c.id == op.id)).scalar_one()
            taken = conn.execute(db.operators.update().where(
                db.operators.c.id == op.id, db.operators.c.next_layout_index == index)
                .values(next_layout_index=index + 1))
            if taken.rowcount != 1:
                raise WebError(409, "busy", "another request of this operator started an "
                               "episode at the same time; ask again")
            lseed = int(layout_seeds(op.sequence_seed, int(index), 1)[0])
            ep_id = conn.execute(e.insert().values(
                operator_id=op.id, layout_index=int(index), layout_seed=lseed, status="open",
                params_digest=self.digest, fps=self.fps, started_at=time.time(), keys="",
                steps=0, revision=0,
            )).inserted_primary_key[0]
            row = self._row(conn, int(ep_id))
        return self._replay(row)

    def episode_json(self, ep: InPlay) -> dict[str, Any]:
        """The episode as the page starts it."""
        return {"episode": ep.episode_id, "layout_seed": ep.layout_seed,
                "layout_index": ep.layout_index, "steps": len(ep.actions),
                "max_steps": self.params.max_steps, "state": state_json(ep.state)}

    @staticmethod
    def _row(conn: sa.Connection, episode_id: int):
        e = db.episodes
        return conn.execute(sa.select(
            e.c.id, e.c.operator_id, e.c.layout_index, e.c.layout_seed, e.c.status,
            e.c["keys"], e.c.revision, e.c.first_batch_at,
        ).where(e.c.id == episode_id)).first()

    def _open_row(self, conn: sa.Connection, op: Operator, episode_id: int):
        """The row of the operator's episode `episode_id`, which must be in play."""
        row = self._row(conn, episode_id)
        if row is None:
            raise WebError(404, "unknown_episode", f"episode {episode_id} does not exist")
        if row.operator_id != op.id:
            raise WebError(403, "not_yours", f"episode {episode_id} is another operator's")
        if row.status in ("finished", "discarded"):
            raise WebError(409, "episode_finished",
                           f"episode {episode_id} is {row.status}; it takes no more keys")
        if row.status != "open":
            raise WebError(409, "not_in_play", f"episode {episode_id} is {row.status}; "
                           "start a new episode")
        return row

    @staticmethod
    def _start_over(conn: sa.Connection, episode_id: int) -> bool:
        """Drop the steps of an open episode (False if it is no longer open)."""
        e = db.episodes
        res = conn.execute(e.update().where(e.c.id == episode_id, e.c.status == "open")
                           .values(keys="", steps=0, first_batch_at=None,
                                   revision=e.c.revision + 1))
        return res.rowcount == 1

    def _replay(self, row) -> InPlay:
        """The episode of `row` as its keys leave it: the cached replay when its keys are
        a prefix of the row's, stepped on to the row's; else a replay from the start."""
        codes = [int(c) for c in row.keys.split(",")] if row.keys else []
        ep = self._in_play.get(row.id)
        if ep is not None and ep.layout_seed == row.layout_seed and (
                ep.keys != codes[:len(ep.keys)]):
            ep.reset()  # started over, or other keys: replay from the layout's start
        if ep is None or ep.layout_seed != row.layout_seed:
            obs, state = self._reset(np.int32(row.layout_seed))
            ep = InPlay(int(row.id), int(row.operator_id), int(row.layout_index),
                        int(row.layout_seed), state, np.asarray(obs))
            ep.reset()
            if len(self._in_play) >= MAX_CACHED:
                self._in_play.clear()
            self._in_play[ep.episode_id] = ep
        rest = codes[len(ep.keys):]
        if rest:
            computed, state = self._steps(ep.state, rest)
            ep.extend(computed, rest, state)
        return ep

    def _steps(self, state: Any, codes: list[int]) -> tuple[list, Any]:
        """Step `codes` from `state`: (obs, action, reward, terminated, truncated) per
        step and the final state; a 422 if the episode ends before the last code."""
        computed = []
        for i, code in enumerate(codes):
            action = key_action(code)
            obs, state, reward, term, trunc, _ = self._step(state, action)
            computed.append((np.asarray(obs), action, float(reward), bool(term), bool(trunc)))
            if (bool(term) or bool(trunc)) and i + 1 < len(codes):
                raise WebError(422, "too_long", f"keys: the episode ends after {i + 1} of "
                               f"these {len(codes)} keys", ends_after=i + 1)
        return computed, state

    def submit_keys(self, op: Operator, episode_id: int, body: Any) -> dict[str, Any]:
        """Replay a batch of key codes; the episode is committed when it ends."""
        if not isinstance(body, dict):
            raise WebError(422, "bad_body", "body: expected a JSON object")
        allowed = {"layout_seed", "params_digest", "start", "keys"}
        unknown = sorted(set(body) - allowed)
        if unknown:
            raise WebError(422, "bad_body",
                           f"body: unknown field {unknown[0]!r} (allowed: {sorted(allowed)})")
        for name in allowed:
            if name not in body:
                raise WebError(422, "bad_body", f"{name}: missing")
        with self.engine.connect() as conn:
            row = self._open_row(conn, op, episode_id)
        if body["params_digest"] != self.digest:
            raise WebError(422, "wrong_digest",
                           "params_digest: the page plays other environment parameters "
                           "than the server; reload the page", expected=self.digest)
        seed = body["layout_seed"]
        if isinstance(seed, bool) or not isinstance(seed, int) or seed != row.layout_seed:
            raise WebError(422, "unknown_seed",
                           f"layout_seed: {seed!r} is not the seed of episode {episode_id}")
        start, keys = body["start"], body["keys"]
        if isinstance(start, bool) or not isinstance(start, int) or start < 0:
            raise WebError(422, "bad_body", "start: expected an integer >= 0")
        if not isinstance(keys, list) or not keys or not all(
                isinstance(k, int) and not isinstance(k, bool) and 0 <= k <= 15 for k in keys):
            raise WebError(422, "bad_keys", "keys: expected a non-empty list of key codes 0..15")
        ep = self._replay(row)
        done_steps = len(ep.actions)
        if start != done_steps:
            raise WebError(409, "out_of_order",
                           f"start: the server has {done_steps} steps of episode "
                           f"{episode_id}, this batch starts at {start}", steps=done_steps)
        max_steps = self.params.max_steps
        if done_steps + len(keys) > max_steps:
            raise WebError(422, "too_long", f"keys: {done_steps} + {len(keys)} steps exceed "
                           f"the episode length {max_steps}", ends_after=max_steps - done_steps)
        now = self.clock()
        first = row.first_batch_at if row.first_batch_at is not None else now
        allowed_steps = 1 + max(self.fps, 5) + self.fps * RATE_SLACK * (now - first)
        if done_steps + len(keys) > allowed_steps:
            raise WebError(429, "too_fast",
                           f"keys: {done_steps + len(keys)} steps after {now - first:.2f} s "
                           f"is faster than {self.fps:g} steps per second")
        computed, state = self._steps(ep.state, keys)
        done = computed[-1][3] or computed[-1][4]
        self._write(op, row, ep, computed, keys, first, done)
        ep.extend(computed, keys, state)
        out = {"episode": ep.episode_id, "steps": len(ep.actions), "done": bool(done),
               "success": bool(ep.terminations[-1]), "state": state_json(state)}
        if done:
            self._in_play.pop(ep.episode_id, None)
            out["progress"] = self.progress(op)
        return out

    def _write(self, op: Operator, row, ep: InPlay, computed: list, codes: list[int],
               first: float, done: bool) -> None:
        """Store the batch: the keys so far, or the whole episode when it is `done`; only
        if the row is still at the revision it was read at (else a 409)."""
        e = db.episodes
        keys = ep.keys + [int(c) for c in codes]
        values: dict[str, Any] = {"keys": ",".join(map(str, keys)), "steps": len(keys),
                                  "first_batch_at": first, "revision": row.revision + 1}
        if done:
            obs = ep.obs + [c[0] for c in computed]
            values.update(
                status="finished", finished_at=time.time(), success=bool(computed[-1][3]),
                obs=db.to_blob(np.stack(obs), np.float32),
                actions=db.to_blob(np.stack(ep.actions + [c[1] for c in computed]),
                                   np.float32),
                rewards=db.to_blob(np.asarray(ep.rewards + [c[2] for c in computed]),
                                   np.float32),
                terminations=db.to_blob(np.asarray(ep.terminations + [c[3] for c in computed]),
                                        np.bool_),
                truncations=db.to_blob(np.asarray(ep.truncations + [c[4] for c in computed]),
                                       np.bool_),
            )
        with self.engine.begin() as conn:
            res = conn.execute(e.update().where(e.c.id == row.id, e.c.status == "open",
                                                e.c.revision == row.revision).values(**values))
            if res.rowcount == 1:
                return
            now = self._open_row(conn, op, row.id)  # raises if it was closed meanwhile
        steps = len(now.keys.split(",")) if now.keys else 0
        raise WebError(409, "out_of_order", f"episode {row.id} changed while this batch was "
                       f"replayed; the server has {steps} steps", steps=steps)

    def restart(self, op: Operator, episode_id: int) -> InPlay:
        """Start the episode in play over on the same layout (its steps are dropped)."""
        with self.engine.begin() as conn:
            self._open_row(conn, op, episode_id)
            if not self._start_over(conn, episode_id):
                self._open_row(conn, op, episode_id)  # closed meanwhile: its 409
            row = self._row(conn, episode_id)
        return self._replay(row)

    def discard(self, op: Operator, episode_id: int) -> dict[str, Any]:
        """Mark one of the operator's finished episodes discarded (kept out of exports)."""
        e = db.episodes
        with self.engine.begin() as conn:
            row = conn.execute(sa.select(e.c.operator_id, e.c.status, e.c.steps)
                               .where(e.c.id == episode_id)).first()
            if row is None:
                raise WebError(404, "unknown_episode", f"episode {episode_id} does not exist")
            if row.operator_id != op.id:
                raise WebError(403, "not_yours", f"episode {episode_id} is another operator's")
            if row.status != "finished":
                raise WebError(409, "not_finished",
                               f"episode {episode_id} is {row.status}; only a finished "
                               "episode can be discarded")
            conn.execute(e.update().where(e.c.id == episode_id, e.c.status == "finished")
                         .values(status="discarded"))
        return {"episode": episode_id, "discarded": True, "steps": int(row.steps),
                "progress": self.progress(op)}
