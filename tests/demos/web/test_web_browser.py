"""A real browser plays: Playwright drives Debian's chromium (launched by path; Playwright's
own browser download is not used) against `mixreplay serve` in a subprocess. A player
arrives, presses keys, finishes, restarts and discards episodes; the database and the
exported dataset hold exactly what was played."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from _webtools import CHROMIUM, CHROMIUM_ARGS, Server, require_web_extra, unavailable

require_web_extra()

import sqlalchemy as sa  # noqa: E402

from mixreplay.demos.web import db  # noqa: E402
from mixreplay.tasks.obstacle_nav.datasets import load_transitions  # noqa: E402


@pytest.fixture(scope="module")
def browser():
    try:
        from playwright.sync_api import Error, sync_playwright
    except ImportError:
        unavailable("the Python package playwright", "pip install -e '.[web]'")
    if not os.access(CHROMIUM, os.X_OK):
        unavailable(CHROMIUM, "apt-get install chromium (make system-deps does it as root)")
    with sync_playwright() as p:
        try:
            b = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS, headless=True)
        except Error as e:
            unavailable(f"a working {CHROMIUM} ({str(e)[:300]})", "apt-get install chromium")
        yield b
        b.close()


def wait_for(page, expr: str, timeout: float = 20.0):
    page.wait_for_function(expr, timeout=timeout * 1000)


def test_a_player_plays_restarts_discards_and_the_data_is_what_was_played(browser, tmp_path):
    db_file = tmp_path / "demos.sqlite"
    server = Server(str(db_file), "--fps", "25", "--consent", "I agree to the test.")
    try:
        page = browser.new_page(viewport={"width": 1000, "height": 700})
        page.goto(server.url + "/")
        assert page.inner_text("#consent-text") == "I agree to the test."
        page.click("#start")  # no name, no consent: refused by the form or the server
        assert page.is_visible("#join")
        page.fill("#name", "Ada")
        page.click("#start")
        wait_for(page, "document.getElementById('join-error').textContent.includes('consent')")
        page.check("#consent")
        page.click("#start")
        wait_for(page, "window.mixreplay.ep !== null && !window.mixreplay.loading")
        g = "window.mixreplay"
        assert page.evaluate(f"{g}.started") is False  # the clock waits for the first key
        time.sleep(0.3)
        assert page.evaluate(f"{g}.local.time") == 0
        # episode 1: hold right until it ends
        page.keyboard.down("ArrowRight")
        wait_for(page, f"{g}.saved.length === 1")
        page.keyboard.up("ArrowRight")
        wait_for(page, f"{g}.ep !== null && !{g}.loading && {g}.queued === 0")
        # episode 2: a few steps up, pause, restart, then W + A until it ends
        page.keyboard.down("ArrowUp")
        wait_for(page, f"{g}.acked >= 3")
        page.keyboard.up("ArrowUp")
        page.keyboard.press(" ")
        paused_at = page.evaluate(f"{g}.local.time")
        time.sleep(0.3)
        assert page.evaluate(f"{g}.local.time") == paused_at and page.evaluate(f"{g}.paused")
        page.keyboard.press(" ")
        page.keyboard.press("r")
        wait_for(page, f"{g}.message.startsWith('restarted')")
        assert page.evaluate(f"{g}.local.time") == 0
        page.keyboard.down("w")
        page.keyboard.down("a")
        wait_for(page, f"{g}.saved.length === 2")
        page.keyboard.up("a")
        page.keyboard.up("w")
        # discard episode 2 with Backspace
        page.keyboard.press("Backspace")
        wait_for(page, f"{g}.message.startsWith('discarded')")
        # episode 3: down-left diagonal
        wait_for(page, f"{g}.ep !== null && !{g}.loading")
        page.keyboard.down("ArrowDown")
        page.keyboard.down("ArrowLeft")
        wait_for(page, f"{g}.saved.length === 2")  # [episode 1, episode 3]
        page.keyboard.up("ArrowLeft")
        page.keyboard.up("ArrowDown")
        shot = Path(os.environ.get("MIXREPLAY_WEB_SCREENSHOT") or tmp_path / "page.png")
        page.screenshot(path=str(shot))
        sent = page.evaluate(f"{g}.sent")
        saved = page.evaluate(f"{g}.saved")
        page.close()
    finally:
        server.stop()
    assert shot.stat().st_size > 10_000
    # what the page sent, per episode: the batches after its last restart
    played: dict[int, list[int]] = {}
    for batch in sent:
        keys = played.setdefault(batch["episode"], [])
        del keys[batch["start"]:]
        keys.extend(batch["keys"])
    engine = db.make_engine(str(db_file))
    with engine.connect() as conn:
        rows = list(conn.execute(sa.select(db.episodes).order_by(db.episodes.c.id)))
    done = [r for r in rows if r.status in ("finished", "discarded")]
    assert [r.status for r in done] == ["finished", "discarded", "finished"]
    assert [r.id for r in done] == saved[:1] + [done[1].id] + saved[1:2]
    for r in done:
        assert [int(c) for c in r.keys.split(",")] == played[r.id], r.id
    assert set(played[done[0].id]) == {2}  # right
    # W then A held after the restart (key events may straddle a step), released after
    assert set(played[done[1].id]) <= {8, 9} and played[done[1].id][-1] == 9
    # S then A: the W+A of the last episode may still be down for its first step (9), and
    # events may straddle a step; the episode ends on down + left
    assert set(played[done[2].id]) <= {0, 4, 5, 8, 9} and played[done[2].id][-1] == 5
    assert played[done[2].id].count(5) >= len(played[done[2].id]) // 2
    data_dir = tmp_path / "data"
    res = subprocess.run([sys.executable, "-m", "mixreplay.cli", "export-demos", "--db",
                          str(db_file), "--dataset", "mixreplay/web-ada-v0", "--data-dir",
                          str(data_dir)], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    tr, meta = load_transitions("mixreplay/web-ada-v0", data_dir=data_dir)
    kept = [done[0], done[2]]
    assert [e["db_episode"] for e in meta["episodes"]] == [r.id for r in kept]
    assert len(tr.reward) == sum(r.steps for r in kept)
    t0 = kept[0].steps
    np.testing.assert_array_equal(np.asarray(tr.reward[:t0]),
                                  db.from_blob(kept[0].rewards, "float32", (t0,)))
