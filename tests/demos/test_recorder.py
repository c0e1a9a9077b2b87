"""The recorder's game fed real posted pygame key events (SDL_VIDEODRIVER=dummy)."""

from __future__ import annotations

import numpy as np
import pygame
import pytest

from mixreplay.demos import record_cli
from mixreplay.demos.keyboard import keys_to_action, layout_seeds
from mixreplay.demos.recorder import Recorder, window_size
from mixreplay.env.core import EnvParams
from mixreplay.tasks.obstacle_nav.datasets import EpisodeWriter, load_transitions

NOOP = [1, 0, 0, 0, 0]
LEFT = [0, 1, 0, 0, 0]
ID = "mixreplay/human-test-v0"


@pytest.fixture(scope="module")
def display():
    pygame.display.init()
    pygame.font.init()
    screen = pygame.display.set_mode(window_size(1024, 600))
    yield screen
    pygame.display.quit()


def make(tmp_path, **kw):
    writer = EpisodeWriter(ID, source="human", data_dir=tmp_path, metadata={"operator": "tess"})
    rec = Recorder(writer, operator="tess", seed=kw.pop("seed", 0), target=kw.pop("target", 1000),
                   **kw)
    pygame.event.clear()
    return writer, rec


def post(kind, key):
    pygame.event.post(pygame.event.Event(kind, key=key, mod=0))


def frame(rec, screen=None):
    rec.pump()
    stepped = rec.tick()
    if screen is not None:
        rec.draw(screen)
    return stepped


def test_left_held_five_steps_moves_minus_x_and_records_left(tmp_path, display):
    writer, rec = make(tmp_path)
    x0 = float(rec.episode.state.agent_pos[0])
    assert not frame(rec)  # the clock waits for the first direction key
    post(pygame.KEYDOWN, pygame.K_LEFT)
    xs = []
    for _ in range(5):
        assert frame(rec, display)
        xs.append(float(rec.episode.state.agent_pos[0]))
    assert np.all(np.diff([x0, *xs]) < 0)  # left on screen is -x
    assert [a.tolist() for a in rec.episode.actions] == [LEFT] * 5
    post(pygame.KEYUP, pygame.K_LEFT)
    frame(rec)
    assert rec.episode.actions[-1].tolist() == NOOP  # no key: the no-op
    writer.close()


def test_diagonal_opposite_keys_and_wasd(tmp_path):
    writer, rec = make(tmp_path)
    post(pygame.KEYDOWN, pygame.K_UP)
    post(pygame.KEYDOWN, pygame.K_RIGHT)
    frame(rec)
    y0 = float(rec.episode.obs[0][3])  # goal - agent, y: falls as the agent moves up
    assert rec.episode.actions[-1].tolist() == [0, 0, 1, 0, 1]
    post(pygame.KEYDOWN, pygame.K_LEFT)  # opposite of RIGHT: cancels, UP remains
    frame(rec)
    assert rec.episode.actions[-1].tolist() == [0, 0, 0, 0, 1]
    for key in (pygame.K_UP, pygame.K_RIGHT, pygame.K_LEFT):
        post(pygame.KEYUP, key)
    post(pygame.KEYDOWN, pygame.K_s)  # WASD: S is down
    post(pygame.KEYDOWN, pygame.K_a)
    frame(rec)
    assert rec.episode.actions[-1].tolist() == [0, 1, 0, 1, 0]
    assert float(rec.episode.obs[2][3]) < y0  # UP moved the agent up (+y)
    assert keys_to_action(1, -1).tolist() == [0, 0, 1, 1, 0]
    writer.close()


def test_pause_restart_discard_and_quit_saves(tmp_path, display):
    writer, rec = make(tmp_path, target=10_000)
    post(pygame.KEYDOWN, pygame.K_RIGHT)
    frame(rec)
    frame(rec)
    post(pygame.KEYDOWN, pygame.K_SPACE)  # pause: no steps
    for _ in range(3):
        assert not frame(rec, display)
    assert len(rec.episode.actions) == 2 and rec.paused
    post(pygame.KEYDOWN, pygame.K_SPACE)
    assert frame(rec)
    post(pygame.KEYDOWN, pygame.K_r)  # restart the same layout, nothing saved
    frame(rec)
    first_layout = rec.episode.layout_index
    assert writer.num_episodes == 0 and len(rec.episode.actions) == 1
    while writer.num_episodes < 2:  # RIGHT still held: play two episodes to the end
        frame(rec)
    assert rec.episode.layout_index == first_layout + 2
    steps_two = writer.num_steps
    post(pygame.KEYDOWN, pygame.K_BACKSPACE)  # discard the second saved episode
    frame(rec)
    assert writer.num_episodes == 1 and writer.num_steps < steps_two
    assert "discarded" in rec.message
    post(pygame.KEYDOWN, pygame.K_ESCAPE)
    frame(rec)
    assert rec.done and not rec.target_reached
    summary = rec.summary()
    assert str(writer.path) in summary and "not saved" in summary
    writer.close()
    tr, meta = load_transitions(ID, data_dir=tmp_path)
    assert tr.size == meta["total_steps"] < steps_two
    ep = meta["episodes"][0]
    assert ep["operator"] == "tess" and ep["layout_index"] == first_layout
    assert ep["layout_seed"] == int(layout_seeds(0, first_layout, 1)[0])
    assert ep["steps"] == tr.size and isinstance(ep["success"], bool)
    assert (tr.action[:, 2] == 1).all()  # RIGHT throughout
    # A new recorder run continues the layout sequence after the discarded one.
    writer2, rec2 = make(tmp_path)
    assert rec2.episode.layout_index == first_layout + 2
    writer2.close()


def test_window_close_quits_and_target_ends_with_summary(tmp_path):
    writer, rec = make(tmp_path, target=30)
    post(pygame.KEYDOWN, pygame.K_d)
    while not rec.done:
        frame(rec)
    assert rec.target_reached and writer.num_steps >= 30
    assert rec.summary().startswith("target reached")
    writer.close()
    writer, rec = make(tmp_path, target=10_000)
    pygame.event.post(pygame.event.Event(pygame.QUIT))
    frame(rec)
    assert rec.quit_requested
    writer.close()


def test_window_fits_small_screens():
    w, h = window_size(800, 600)
    assert w <= 800 and h <= 600 and w == h + h // 2
    assert window_size(3840, 2160)[1] <= 800
    assert window_size(0, 0) == window_size(1024, 768)


def test_cli_refuses_bad_options(tmp_path, capsys):
    import argparse

    parser = argparse.ArgumentParser()
    record_cli.add_arguments(parser)
    for argv, flag in ((["--operator", " "], "--operator"), (["--operator", "a", "--fps", "0"],
                       "--fps"), (["--operator", "a", "--dataset", "bad id"], "dataset id")):
        args = parser.parse_args([*argv, "--data-dir", str(tmp_path)])
        assert record_cli.run(args) == 2
        assert flag in capsys.readouterr().err
    assert not any(tmp_path.iterdir())


def test_other_params_not_mixed_into_a_dataset(tmp_path):
    EpisodeWriter(ID, source="human", data_dir=tmp_path).close()
    with pytest.raises(ValueError, match="env_params"):
        EpisodeWriter(ID, source="human", data_dir=tmp_path, env_params=EnvParams(max_steps=9))


@pytest.mark.parametrize("pos, edge", [((2.5, -0.3), "right"), ((-0.2, 4.0), "top"),
                                       ((-3.0, -3.0), "bottom-left")])
def test_agent_pushed_out_of_the_square_stays_visible(tmp_path, display, pos, edge):
    """An arrow in the agent's colour on the edge of the game square, where it left."""
    from mixreplay.env import render

    writer, rec = make(tmp_path)
    rec.episode.state = rec.episode.state.replace(agent_pos=np.asarray(pos, np.float32))
    screen = pygame.Surface(window_size(1024, 600))  # what the window shows, off-screen
    rec.draw(screen)
    w, h = screen.get_size()
    side = min(h, w * 2 // 3)
    pixels = np.transpose(pygame.surfarray.array3d(screen), (1, 0, 2))[:side, :side]
    ys, xs = np.nonzero(np.all(pixels == render.AGENT_COLOR, axis=-1))
    assert len(xs) > 20, "the agent is nowhere on the game screen"
    band = side // 12
    where = {"right": xs.min() >= side - band, "top": ys.max() < band,
             "bottom-left": xs.max() < band and ys.min() >= side - band}
    assert where[edge], (xs.min(), xs.max(), ys.min(), ys.max())
    writer.close()
