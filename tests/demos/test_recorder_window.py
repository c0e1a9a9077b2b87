"""`mixreplay record` in a real X window (Xvfb), driven by xdotool key presses.

One recorder run holds LEFT and is killed with SIGKILL mid-episode: every finished episode
must load. A second run holds UP, appends, continues the layout sequence and quits
with Esc, printing where the data went. `make test` installs xvfb and xdotool; without
them the test skips on a user's machine and fails in CI (`_require`).
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from _require import require

from mixreplay.tasks.obstacle_nav.datasets import dataset_path, load_transitions

require(
    shutil.which("Xvfb") is not None and shutil.which("xdotool") is not None,
    "needs the Xvfb and xdotool binaries (`make system-deps` installs them)",
)
ID = "mixreplay/human-xena-v0"


@pytest.fixture
def xdisplay():
    """A private Xvfb server on a free display number (Xvfb picks it: -displayfd)."""
    proc = subprocess.Popen(
        ["Xvfb", "-displayfd", "1", "-screen", "0", "1024x768x24", "-nolisten", "tcp"],
        stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
    )
    try:
        number = proc.stdout.readline().strip()
        assert number.isdigit(), "Xvfb did not report a display number"
        yield f":{number}"
    finally:
        proc.terminate()
        try:
            proc.wait(5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def xdo(display: str, *args: str) -> None:
    subprocess.run(["xdotool", *args], env={**os.environ, "DISPLAY": display}, check=True,
                   timeout=20, capture_output=True)


def start_recorder(display: str, data_dir: Path) -> subprocess.Popen:
    env = {**os.environ, "DISPLAY": display, "SDL_VIDEODRIVER": "x11"}
    return subprocess.Popen(
        [sys.executable, "-m", "mixreplay.cli", "record", "--operator", "Xena", "--fps", "40",
         "--data-dir", str(data_dir)],
        env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )


def total_episodes(data_dir: Path) -> int:
    meta = dataset_path(ID, data_dir) / "data" / "metadata.json"
    try:
        return json.loads(meta.read_text())["total_episodes"]
    except (OSError, ValueError, KeyError):
        return 0


def wait_for(cond, proc: subprocess.Popen, timeout: float, what: str) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return
        if proc.poll() is not None:
            pytest.fail(f"recorder exited early ({proc.returncode}): {proc.stderr.read()}")
        time.sleep(0.05)
    proc.kill()
    pytest.fail(f"timed out waiting for {what}")


def wait_for_window(display: str, proc: subprocess.Popen) -> None:
    def shown() -> bool:
        out = subprocess.run(["xdotool", "search", "--pid", str(proc.pid)],
                             env={**os.environ, "DISPLAY": display}, capture_output=True,
                             text=True)
        return bool(out.stdout.strip())

    wait_for(shown, proc, 60, "the recorder window")
    # No window manager: keyboard focus follows the pointer, so put it on the window.
    xdo(display, "mousemove", "50", "50")


def test_real_window_kill_mid_episode_then_append(tmp_path, xdisplay):
    proc = start_recorder(xdisplay, tmp_path)
    try:
        wait_for_window(xdisplay, proc)
        xdo(xdisplay, "keydown", "Left")
        wait_for(lambda: total_episodes(tmp_path) >= 2, proc, 60, "two saved episodes")
        time.sleep(0.2)  # 8 steps into the next episode at 40 steps/s
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    finally:
        xdo(xdisplay, "keyup", "Left")
        if proc.poll() is None:
            proc.kill()
    tr, meta = load_transitions(ID, data_dir=tmp_path)
    first = meta["total_episodes"]
    assert first >= 2 and tr.size == meta["total_steps"]
    assert (tr.action == [0, 1, 0, 0, 0]).all()  # LEFT held throughout, recorded as LEFT
    assert meta["source"] == "human" and meta["operators"] == ["Xena"]
    starts = np.r_[0, np.flatnonzero(tr.terminated | tr.truncated)[:-1] + 1]
    assert (tr.next_obs[starts, 0] < 0).all()  # first step of each episode: velocity -x
    layouts = [e["layout_index"] for e in meta["episodes"]]
    assert layouts == list(range(first))

    proc = start_recorder(xdisplay, tmp_path)
    try:
        wait_for_window(xdisplay, proc)
        xdo(xdisplay, "keydown", "Up")
        wait_for(lambda: total_episodes(tmp_path) >= first + 2, proc, 60, "two more episodes")
        xdo(xdisplay, "keyup", "Up")
        xdo(xdisplay, "key", "Escape")
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    assert str(dataset_path(ID, tmp_path)) in out and "MINARI_DATASETS_PATH" in out
    tr2, meta2 = load_transitions(ID, data_dir=tmp_path)
    assert meta2["total_episodes"] >= first + 2
    np.testing.assert_array_equal(tr2.obs[: tr.size], tr.obs)  # the first run's episodes are intact
    new = tr2.take(np.arange(tr.size, tr2.size))
    assert (new.action[:, 4] == 1).any() and not new.action[:, 1].any()  # UP, never LEFT
    assert [e["layout_index"] for e in meta2["episodes"]] == list(range(meta2["total_episodes"]))
