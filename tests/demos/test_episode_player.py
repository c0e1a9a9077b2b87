"""`mixreplay episodes --replay`: a replayed evaluation episode played back step by step.

On a tiny study's checkpoint: the player fed posted key events shows, step after step,
the replay's positions (the agent's gold disk drawn where the replay has it), and the
command in a real X window (Xvfb, driven by xdotool) prints and draws the same
positions as `tasks.obstacle_nav.episodes.replay_checkpoints`. Without Xvfb and xdotool the window
test skips on a user's machine and fails in CI (`_require`).
"""

from __future__ import annotations

import io
import os
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pygame
import pytest
from _require import require
from _tiny import EPISODES_STUDY, shared_run

from mixreplay.demos.episode_player import EpisodePlayer, played_episodes
from mixreplay.env.core import EnvParams
from mixreplay.env.render import AGENT_COLOR, world_to_screen
from mixreplay.tasks.obstacle_nav import episodes as E

PARAMS = EnvParams()


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> Path:
    """A tiny study with the cell p1_s0 checkpointed at episode 4 (shared, read only)."""
    return shared_run(tmp_path_factory, EPISODES_STUDY)


@pytest.fixture(scope="module")
def replayed(run):
    (rep,) = E.replay_checkpoints(run, [E.resolve_checkpoint(run, "p1_s0", 4)])
    return rep


def agent_centre(rgb: np.ndarray) -> np.ndarray:
    """Pixel centre (x, y) of the agent's gold disk in an (H, W, 3) picture."""
    ys, xs = np.nonzero((rgb == AGENT_COLOR).all(-1))
    assert xs.size > 20, "no agent drawn"
    return np.array([xs.mean(), ys.mean()])


def surface_rgb(surface: pygame.Surface) -> np.ndarray:
    return np.transpose(pygame.surfarray.array3d(surface), (1, 0, 2))


def key(k: int) -> pygame.event.Event:
    return pygame.event.Event(pygame.KEYDOWN, key=k, mod=0, unicode="")


def test_player_steps_through_the_replayed_positions(replayed):
    pygame.font.init()
    out = io.StringIO()
    episodes = played_episodes(replayed.episodes, replayed.labels)
    player = EpisodePlayer(episodes, PARAMS, title="p1_s0", out=out)
    surface = pygame.Surface((600, 400))
    side = 400  # the game screen: the left square
    eps = replayed.episodes
    for t in range(1, 6):
        player.handle_event(key(pygame.K_RIGHT))
        assert player.t == t and not player.playing
        np.testing.assert_array_equal(player.position, eps.positions[0, t])
        player.draw(surface)
        drawn = agent_centre(surface_rgb(surface)[:, :side])
        np.testing.assert_allclose(drawn, world_to_screen(eps.positions[0, t], side), atol=1.5)
    player.handle_event(key(pygame.K_LEFT))
    assert player.t == 4
    # Space plays one step a tick to the episode's end and stops there.
    player.handle_event(key(pygame.K_SPACE))
    while player.playing:
        player.tick()
    assert player.t == int(eps.steps[0])
    player.handle_event(key(pygame.K_n))
    assert (player.index, player.t) == (1, 0)
    player.handle_event(key(pygame.K_END))
    assert player.t == int(eps.steps[1])
    player.handle_event(key(pygame.K_ESCAPE))
    assert player.quit_requested
    lines = out.getvalue().splitlines()
    assert lines[0] == (f"layout -1 step 0/{int(eps.steps[0])}: agent "
                        f"{float(eps.positions[0, 0, 0])!r} {float(eps.positions[0, 0, 1])!r}")
    assert lines[1].startswith("layout -1 step 1/")
    # Every printed position is the replay's, exactly.
    for line in lines:
        seed, t, x, y = _parse(line)
        i = list(eps.layout_seeds).index(seed)
        assert (x, y) == tuple(float(v) for v in eps.positions[i, t])


def _parse(line: str) -> tuple[int, int, float, float]:
    head, pos = line.split(": agent ")
    _, seed, _, step = head.split()
    x, y = pos.split()
    return int(seed), int(step.split("/")[0]), float(x), float(y)


# ------------------------------------------------------------------- a real X window


@pytest.fixture
def xdisplay():
    require(shutil.which("Xvfb") is not None and shutil.which("xdotool") is not None,
            "needs the Xvfb and xdotool binaries (`make system-deps` installs them)")
    proc = subprocess.Popen(
        ["Xvfb", "-displayfd", "1", "-screen", "0", "1024x768x24", "-nolisten", "tcp"],
        stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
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


def xdo(display: str, *args: str) -> str:
    return subprocess.run(["xdotool", *args], env={**os.environ, "DISPLAY": display},
                          check=True, timeout=20, capture_output=True, text=True).stdout


def test_replay_window_shows_the_replayed_episode(run, replayed, xdisplay):
    from PIL import ImageGrab

    env = {**os.environ, "DISPLAY": xdisplay, "SDL_VIDEODRIVER": "x11"}
    proc = subprocess.Popen(
        [sys.executable, "-m", "mixreplay.cli", "episodes", str(run), "--cell", "p1_s0",
         "--checkpoint", "4", "--layouts", "-2", "-3", "--replay"],
        env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(iter(proc.stdout.readline, "")),
                              daemon=True)
    reader.start()

    def wait_for(cond, what: str) -> None:
        end = time.monotonic() + 90
        while time.monotonic() < end:
            if cond():
                return
            if proc.poll() is not None:
                pytest.fail(f"exited early ({proc.returncode}): {proc.stderr.read()}")
            time.sleep(0.05)
        proc.kill()
        pytest.fail(f"timed out waiting for {what}; printed {lines}")

    eps = replayed.episodes  # layouts -1 to -4; the window plays -2 and -3
    try:
        wait_for(lambda: subprocess.run(["xdotool", "search", "--pid", str(proc.pid)],
                                        env=env, capture_output=True).stdout.strip(),
                 "the window")
        window = xdo(xdisplay, "search", "--pid", str(proc.pid)).split()[0]
        xdo(xdisplay, "mousemove", "50", "50")  # no window manager: focus follows the pointer
        wait_for(lambda: any(line.startswith("layout -2 step 0/") for line in lines),
                 "the first step shown")
        n = min(5, int(eps.steps[1]))
        for t in range(1, n + 1):
            xdo(xdisplay, "key", "--window", window, "Right")
            wait_for(lambda t=t: any(line.startswith(f"layout -2 step {t}/") for line in lines),
                     f"step {t}")
        seed, t, x, y = _parse(lines[-1])
        assert (seed, t) == (-2, n)
        assert (x, y) == tuple(float(v) for v in eps.positions[1, n])
        # The window draws the agent where the replay has it after step n.
        time.sleep(0.3)  # a frame or two after the key
        geometry = dict(line.strip().split(": ", 1) for line in
                        xdo(xdisplay, "getwindowgeometry", window).splitlines()[1:])
        left, top = (int(v) for v in geometry["Position"].split()[0].split(","))
        width, height = (int(v) for v in geometry["Geometry"].split("x"))
        shot = np.asarray(ImageGrab.grab(bbox=(left, top, left + width, top + height),
                                         xdisplay=xdisplay).convert("RGB"))
        side = min(height, max(1, width * 2 // 3))
        np.testing.assert_allclose(agent_centre(shot[:side, :side]),
                                   world_to_screen(eps.positions[1, n], side), atol=2.0)
        xdo(xdisplay, "key", "--window", window, "n")
        wait_for(lambda: any(line.startswith("layout -3 step 0/") for line in lines),
                 "the next episode")
        xdo(xdisplay, "key", "--window", window, "Escape")
        proc.wait(30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, proc.stderr.read()
    for line in lines:
        seed, t, x, y = _parse(line)
        i = list(eps.layout_seeds).index(seed)
        assert (x, y) == tuple(float(v) for v in eps.positions[i, t])
