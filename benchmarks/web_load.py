"""Load test of `mixreplay serve`: N simulated players at once (default 50) play for a
minute at the fixed rate (10 steps/s) against a server in a subprocess (SQLite file);
reports episodes saved, whether any acknowledged episode is missing or differs in the
database, and the latency of a key batch (median, p95, max).

    python benchmarks/web_load.py [--players 50] [--seconds 60] [--db URL]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import httpx

from mixreplay.demos.web.loadgen import check_database, run_players


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--players", type=int, default=50)
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--fps", type=float, default=10.0)
    ap.add_argument("--db", default=None, help="database URL (default: a fresh SQLite file)")
    args = ap.parse_args()
    tmp = tempfile.mkdtemp(prefix="mixreplay-load-")
    db_url = args.db or f"sqlite:///{Path(tmp) / 'load.sqlite'}"
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    url = f"http://127.0.0.1:{port}"
    server = subprocess.Popen([sys.executable, "-m", "mixreplay.cli", "serve", "--db", db_url,
                               "--port", str(port), "--fps", str(args.fps),
                               "--joins-per-second", "100"])
    try:
        deadline = time.monotonic() + 120
        while True:
            try:
                if httpx.get(url + "/api/config", timeout=1).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            if server.poll() is not None or time.monotonic() > deadline:
                print("error: the server did not start", file=sys.stderr)
                return 1
            time.sleep(0.2)
        t0 = time.monotonic()
        logs = asyncio.run(run_players(url, args.players, args.seconds, args.fps))
        wall = time.monotonic() - t0
    finally:
        server.terminate()
        server.wait(30)
    out = check_database(db_url, logs)
    out["wall_seconds"] = round(wall, 1)
    out["fps"] = args.fps
    print(json.dumps(out, indent=1))
    print(f"{out['players']} players for {args.seconds:g} s ({wall:.1f} s with the last "
          f"episodes): {out['episodes_acknowledged']} episodes saved, "
          f"{out['episodes_in_database']} in the database, {out['lost']} lost, "
          f"{out['wrong_keys']} differing, {out['errors']} errors; key batch latency median "
          f"{out['latency_median_ms']:.1f} ms, p95 {out['latency_p95_ms']:.1f} ms")
    return 0 if out["lost"] == 0 and out["wrong_keys"] == 0 and out["errors"] == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
