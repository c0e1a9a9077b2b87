"""`mixreplay record` without a display: refused at once, nothing created; the tests'
explicit opt-in (MIXREPLAY_RECORD_ALLOW_HEADLESS=1) to run it in SDL's dummy driver.

Kept apart from test_recorder.py: these open and close the display themselves.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys

import pygame
import pytest

from mixreplay.demos import record_cli
from mixreplay.demos.recorder import HEADLESS_ENV, NoDisplayError, open_window
from mixreplay.tasks.obstacle_nav.datasets import load_transitions


def post(kind, key):
    pygame.event.post(pygame.event.Event(kind, key=key, mod=0))


def test_record_without_a_display_refuses_fast_and_creates_nothing(tmp_path):
    """`env -u DISPLAY -u SDL_VIDEODRIVER mixreplay record --operator t` must refuse at
    once, not wait forever on an invisible (offscreen) window."""
    env = {k: v for k, v in os.environ.items()
           if k not in ("DISPLAY", "WAYLAND_DISPLAY", "SDL_VIDEODRIVER", HEADLESS_ENV)}
    try:
        proc = subprocess.run(
            [sys.executable, "-m", "mixreplay.cli", "record", "--operator", "t",
             "--data-dir", str(tmp_path)],
            env=env, capture_output=True, text=True, timeout=90,
        )
    except subprocess.TimeoutExpired:
        pytest.fail("record hung without a display")
    assert proc.returncode == 2, proc.stderr
    err = proc.stderr.strip()
    assert "needs a display" in err and "DISPLAY" in err and "xvfb-run" in err
    assert "Traceback" not in err
    assert not any(tmp_path.iterdir())  # no dataset for a window nobody saw


def test_the_dummy_driver_is_refused_without_the_opt_in(monkeypatch):
    monkeypatch.delenv(HEADLESS_ENV, raising=False)
    assert os.environ["SDL_VIDEODRIVER"] == "dummy"  # set by conftest
    with pytest.raises(NoDisplayError, match="'dummy' video driver, which shows no window"):
        open_window()
    assert not pygame.display.get_init()


def test_headless_opt_in_for_tests_records_posted_keys(tmp_path, monkeypatch, capsys):
    """The explicit opt-in (tests only) lets `record` run in the dummy driver."""
    monkeypatch.setenv(HEADLESS_ENV, "1")
    parser = argparse.ArgumentParser()
    record_cli.add_arguments(parser)
    args = parser.parse_args(["--operator", "tess", "--target", "30", "--fps", "240",
                              "--data-dir", str(tmp_path)])
    pygame.display.init()
    pygame.event.clear()
    post(pygame.KEYDOWN, pygame.K_d)  # held right until the target
    assert record_cli.run(args) == 0
    assert "target reached" in capsys.readouterr().out
    tr, meta = load_transitions("mixreplay/human-tess-v0", data_dir=tmp_path)
    assert tr.size >= 30 and (tr.action[:, 2] == 1).all()


def test_record_data_dir_that_is_a_file_is_refused_first(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv(HEADLESS_ENV, "1")
    blocker = tmp_path / "file"
    blocker.write_text("keep me")
    parser = argparse.ArgumentParser()
    record_cli.add_arguments(parser)
    assert record_cli.run(parser.parse_args(["--operator", "a", "--data-dir", str(blocker)])) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"error: --data-dir: {blocker}: exists and is not a directory"
    assert blocker.read_text() == "keep me"

