"""The Starlette application of `mixreplay serve`: the page, its static files and the JSON API.

API (JSON bodies, `Authorization: Bearer <token>` after joining):

- `GET  /api/config`: fps, environment parameters and their digest, consent text.
- `POST /api/join {name, consent}`: a new operator; returns its token.
- `GET  /api/me`: the operator's progress.
- `POST /api/episodes`: the operator's next layout (an episode in play restarts).
- `POST /api/episodes/{id}/keys {layout_seed, params_digest, start, keys}`: key codes
  to replay; when the episode ends it is committed before the answer.
- `POST /api/episodes/{id}/restart`, `POST /api/episodes/{id}/discard`.

Bad input gets a 4xx with `{"error", "detail"}` and changes nothing: bodies over
`max_body` bytes (413), malformed JSON (400), wrong fields (422), another operator's
episode (403), finished episodes (409), floods (429, per operator and per client address;
unknown tokens spend the address's allowance before they are looked up).
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from starlette.applications import Starlette
from starlette.requests import ClientDisconnect, Request
from starlette.responses import FileResponse, JSONResponse, Response
from starlette.routing import Mount, Route
from starlette.staticfiles import StaticFiles

from mixreplay.demos.web.game import Game, WebError

STATIC = Path(__file__).with_name("static")


@dataclass
class Limits:
    """Request limits of the server."""

    max_body: int = 4096
    """Largest request body accepted, in bytes (a full episode of keys is < 200)."""
    token_rate: float = 40.0
    """Requests per second one operator may sustain (a player at 10 fps needs ~12)."""
    token_burst: float = 80.0
    """Requests one operator may send at once."""
    ip_rate: float = 2.0
    """Joins, and requests without a token or with a token this server has not seen, per
    second one client address may sustain."""
    ip_burst: float = 30.0
    """Joins, and requests without a token or with a token this server has not seen, one
    client address may send at once."""


class Bucket:
    """Token buckets by key: `allow(key)` spends one token if there is one."""

    def __init__(self, rate: float, burst: float, clock=time.monotonic):
        self.rate, self.burst, self.clock = float(rate), float(burst), clock
        self._state: dict[str, tuple[float, float]] = {}

    def allow(self, key: str) -> bool:
        now = self.clock()
        tokens, last = self._state.get(key, (self.burst, now))
        tokens = min(self.burst, tokens + (now - last) * self.rate)
        if len(self._state) > 100_000:  # forget idle clients rather than grow without bound
            self._state = {k: v for k, v in self._state.items() if now - v[1] < 60}
        if tokens < 1.0:
            self._state[key] = (tokens, now)
            return False
        self._state[key] = (tokens - 1.0, now)
        return True


def _error(e: WebError) -> JSONResponse:
    headers = {"Retry-After": "1"} if e.status == 429 else None
    return JSONResponse(e.body(), status_code=e.status, headers=headers)


def create_app(game: Game, limits: Limits | None = None, clock=time.monotonic) -> Starlette:
    """The ASGI app serving `game` (`clock` times the flood limits): the page, the JSON
    API behind the request limits, and the static files."""
    limits = limits or Limits()
    floods = _flood_buckets(limits, clock)
    routes = [Route("/", _index), *_api_routes(game, limits, floods), _static_files()]
    return Starlette(routes=routes)


@dataclass
class _Floods:
    """The token buckets of the flood limits: one per operator, one per client address."""

    by_token: Bucket
    by_ip: Bucket


def _flood_buckets(limits: Limits, clock) -> _Floods:
    return _Floods(by_token=Bucket(limits.token_rate, limits.token_burst, clock),
                   by_ip=Bucket(limits.ip_rate, limits.ip_burst, clock))


async def _read_json(request: Request, max_body: int) -> Any:
    """The request's JSON body ({} when empty), refused past `max_body` bytes whether
    declared or streamed."""
    declared = request.headers.get("content-length")
    if declared is not None and (not declared.isdigit() or int(declared) > max_body):
        raise WebError(413, "too_large", f"body: larger than {max_body} bytes")
    chunks, size = [], 0
    try:
        async for chunk in request.stream():
            size += len(chunk)
            if size > max_body:
                raise WebError(413, "too_large", f"body: larger than {max_body} bytes")
            chunks.append(chunk)
    except ClientDisconnect:  # e.g. closed for sending its body too slowly
        raise WebError(400, "disconnected", "body: the connection closed before it "
                       "arrived") from None
    raw = b"".join(chunks)
    if not raw:
        return {}
    try:
        return json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, ValueError):
        raise WebError(400, "bad_json", "body: not valid UTF-8 JSON") from None
    except RecursionError:  # a small body can nest deeper than the parser recurses
        raise WebError(400, "bad_json", "body: JSON nested too deeply") from None


def _client_key(request: Request) -> str:
    return request.client.host if request.client else "?"


def _authenticate(request: Request, game: Game, floods: _Floods):
    """The operator of the request's bearer token, after the flood limits.

    A token this server has seen is limited per operator. Any other request (no token,
    or a token not seen yet, made up or not) first spends from its client address's
    allowance, and only then is the token looked up in the database: made-up tokens
    neither get an allowance of their own nor cost more lookups than the address may
    make."""
    header = request.headers.get("authorization", "")
    token = header[7:].strip() if header.lower().startswith("bearer ") else None
    op = game.known_operator(token) if token else None
    if op is None:
        if not floods.by_ip.allow(_client_key(request)):
            raise WebError(429, "flood", "too many requests from this address; slow down")
        op = game.operator(token)
    if not floods.by_token.allow(str(op.id)):
        raise WebError(429, "flood", "too many requests with this token; slow down")
    return op


MAX_EPISODE_ID = 2**31 - 1
"""The largest id the episodes table holds (a 32-bit integer column on PostgreSQL)."""


def _episode_id(request: Request) -> int:
    """The episode id of the URL; ids no row can have are a 404 before any query."""
    raw = request.path_params["episode"]
    if not raw.isascii() or not raw.isdigit() or len(raw) > 12 or int(raw) > MAX_EPISODE_ID:
        raise WebError(404, "unknown_episode", f"episode {raw!r} does not exist")
    return int(raw)


def _endpoint(fn):
    """An API handler as a route endpoint: its result as JSON, a WebError as its answer."""
    async def wrapped(request: Request) -> Response:
        try:
            return JSONResponse(await fn(request))
        except WebError as e:
            return _error(e)
    return wrapped


async def _index(request: Request) -> Response:
    return FileResponse(STATIC / "index.html", headers={"Cache-Control": "no-cache"})


def _api_routes(game: Game, limits: Limits, floods: _Floods) -> list[Route]:
    """The JSON API's routes (see the module docstring)."""

    def auth(request: Request):
        return _authenticate(request, game, floods)

    async def read_json(request: Request) -> Any:
        return await _read_json(request, limits.max_body)

    @_endpoint
    async def config(request: Request):
        return game.config()

    @_endpoint
    async def join(request: Request):
        if not floods.by_ip.allow(_client_key(request)):
            raise WebError(429, "flood", "too many joins from this address; slow down")
        body = await read_json(request)
        if not isinstance(body, dict):
            raise WebError(422, "bad_body", "body: expected a JSON object")
        token, op = game.join(body.get("name"), body.get("consent"))
        return {"token": token, "operator": op.name, "progress": game.progress(op)}

    @_endpoint
    async def me(request: Request):
        return {"progress": game.progress(auth(request))}

    @_endpoint
    async def new_episode(request: Request):
        op = auth(request)
        await read_json(request)
        return game.episode_json(game.new_episode(op))

    @_endpoint
    async def keys(request: Request):
        op = auth(request)
        ep = _episode_id(request)
        body = await read_json(request)
        return game.submit_keys(op, ep, body)

    @_endpoint
    async def restart(request: Request):
        op = auth(request)
        ep = _episode_id(request)
        await read_json(request)
        return game.episode_json(game.restart(op, ep))

    @_endpoint
    async def discard(request: Request):
        op = auth(request)
        ep = _episode_id(request)
        await read_json(request)
        return game.discard(op, ep)

    return [
        Route("/api/config", config),
        Route("/api/join", join, methods=["POST"]),
        Route("/api/me", me),
        Route("/api/episodes", new_episode, methods=["POST"]),
        Route("/api/episodes/{episode}/keys", keys, methods=["POST"]),
        Route("/api/episodes/{episode}/restart", restart, methods=["POST"]),
        Route("/api/episodes/{episode}/discard", discard, methods=["POST"]),
    ]


def _static_files() -> Mount:
    return Mount("/static", StaticFiles(directory=STATIC), name="static")
