"""Serve a page where anyone with the link plays ObstacleNav and records demonstrations.

Each player gives a name (and ticks the consent line), then plays their own seeded
layout sequence with the arrow keys or WASD at a fixed step rate; Space pauses, R
restarts the episode, Backspace discards the last saved one. The browser sends only key
codes: the server replays them through the environment's step and commits every
finished episode to the database (a SQLite file by default, PostgreSQL by URL) before
the next starts. `mixreplay export-demos` turns the database into a Minari dataset.
"""

from __future__ import annotations

import argparse
import socket
import sys

from mixreplay.demos.web.game import DEFAULT_CONSENT

KEEP_ALIVE = 5
"""Seconds an idle keep-alive connection stays open between requests."""
MAX_REQUEST_HEAD = 8192
"""Bytes of request line and headers accepted (the page sends < 1 KiB); more is a 400."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of `mixreplay serve`."""
    parser.add_argument("--db", default="demos.sqlite",
                        help="database URL (sqlite:///FILE, postgresql://USER@HOST/DB) or a "
                        "SQLite file path (default: demos.sqlite)")
    parser.add_argument("--host", default="127.0.0.1",
                        help="address to listen on (default: 127.0.0.1; 0.0.0.0 for all)")
    parser.add_argument("--port", type=int, default=8000,
                        help="port (default: 8000; 0: a free one, printed at start)")
    parser.add_argument("--fps", type=float, default=10.0,
                        help="environment steps per second (default: 10)")
    parser.add_argument("--target", type=int, default=100_000,
                        help="transitions to collect over all players, shown as progress "
                        "(default: 100000)")
    parser.add_argument("--consent", default=DEFAULT_CONSENT,
                        help="the consent line each player ticks before playing")
    parser.add_argument("--joins-per-second", type=float, default=2.0,
                        help="sustained joins (and requests without a token, or with one "
                        "this server has not seen) per client address, with bursts of 15x "
                        "(default: 2)")
    parser.add_argument("--request-timeout", type=float, default=10.0,
                        help="seconds a client has to send a whole request (head and body) "
                        "from its first byte; slower connections are closed (default: 10)")
    parser.add_argument("--connections-per-address", type=int, default=100,
                        help="open connections one client address may hold; more are closed "
                        "at once (default: 100; 0: no limit, for use behind a reverse "
                        "proxy, where every connection comes from the proxy)")
    parser.add_argument("--max-connections", type=int, default=1000,
                        help="connections and requests in progress past which requests "
                        "are answered 503 (uvicorn's limit_concurrency; default: 1000)")


def run(args: argparse.Namespace) -> int:
    """Migrate the database, then serve until interrupted."""
    try:
        import uvicorn
    except ImportError:
        print("error: mixreplay serve needs the web extra: pip install 'mixreplay[web]'",
              file=sys.stderr)
        return 2
    import sqlalchemy as sa

    from mixreplay.demos.web import db
    from mixreplay.demos.web.app import Limits, create_app
    from mixreplay.demos.web.connections import bounded_h11
    from mixreplay.demos.web.game import Game

    if not 0 < args.fps <= 240:
        print(f"error: --fps: must be in (0, 240], got {args.fps}", file=sys.stderr)
        return 2
    if not 0 <= args.port <= 65535:
        print(f"error: --port: must be in [0, 65535], got {args.port}", file=sys.stderr)
        return 2
    if args.target < 1:
        print(f"error: --target: must be >= 1, got {args.target}", file=sys.stderr)
        return 2
    if not args.joins_per_second > 0:
        print("error: --joins-per-second: must be > 0", file=sys.stderr)
        return 2
    if not 0 < args.request_timeout <= 3600:
        print(f"error: --request-timeout: must be in (0, 3600], got {args.request_timeout}",
              file=sys.stderr)
        return 2
    if args.connections_per_address < 0:
        print("error: --connections-per-address: must be >= 0 (0: no limit), got "
              f"{args.connections_per_address}", file=sys.stderr)
        return 2
    if args.max_connections < 1:
        print(f"error: --max-connections: must be >= 1, got {args.max_connections}",
              file=sys.stderr)
        return 2
    try:
        sock = bind(args.host, args.port)
    except OSError as e:
        print(f"error: --port {args.port}: cannot listen on {args.host}:{args.port} "
              f"({e.strerror or e})", file=sys.stderr)
        return 2
    try:
        engine = db.make_engine(args.db)
        db.migrate(engine)
    except (sa.exc.SQLAlchemyError, sa.exc.ArgumentError, ImportError) as e:
        print(f"error: --db {args.db}: cannot open or migrate the database ({e})",
              file=sys.stderr)
        sock.close()
        return 2
    game = Game(engine, fps=args.fps, target=args.target, consent=args.consent)
    game.warm_up()
    limits = Limits(ip_rate=args.joins_per_second, ip_burst=15 * args.joins_per_second)
    port = sock.getsockname()[1]
    host = f"[{args.host}]" if ":" in args.host else args.host
    print(f"serving on http://{host}:{port}/ (database {engine.url!r})", flush=True)
    config = uvicorn.Config(
        create_app(game, limits), log_level="warning", access_log=False,
        http=bounded_h11(args.request_timeout, args.connections_per_address),
        limit_concurrency=args.max_connections, timeout_keep_alive=KEEP_ALIVE,
        h11_max_incomplete_event_size=MAX_REQUEST_HEAD)
    uvicorn.Server(config).run(sockets=[sock])
    return 0


def bind(host: str, port: int) -> socket.socket:
    """A TCP socket bound to `host`:`port` and listening (OSError if the port is taken),
    so that nothing is announced as served before the port is ours."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_STREAM)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.bind((host, port))
        sock.listen(2048)
    except OSError:
        sock.close()
        raise
    return sock
