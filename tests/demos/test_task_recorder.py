"""The keyboard recorder on Gymnasium tasks: key maps, episodes saved as a Minari
dataset after each one (equal to a replay of the keys), discard, resume, the window."""

from __future__ import annotations

import json

import numpy as np
import pygame
import pytest
from _require import require_import

minari = require_import("minari", "needs Minari")
require_import("Box2D", "needs Box2D (pip install -e '.[box2d]')")
require_import("gymnasium_robotics", "needs gymnasium-robotics (pip install -e '.[robotics]')")

from mixreplay.cli import main  # noqa: E402
from mixreplay.demos.task_recorder import KEY_MAPS, TaskRecorder  # noqa: E402
from mixreplay.tasks import demonstrators  # noqa: E402

LUNAR = "LunarLanderContinuous-v3"
ID = "mixreplay/human-tess-lunar-v0"


def test_key_maps_act_within_the_box() -> None:
    low, high = np.array([-1.0, -1.0]), np.array([1.0, 1.0])
    lunar = KEY_MAPS[LUNAR]
    assert lunar.action(set(), low, high).tolist() == [-1.0, 0.0]  # engines off
    assert lunar.action({"up"}, low, high).tolist() == [1.0, 0.0]
    assert lunar.action({"up", "w"}, low, high).tolist() == [1.0, 0.0]  # clipped
    assert lunar.action({"up", "left"}, low, high).tolist() == [1.0, -1.0]
    assert lunar.action({"left", "right"}, low, high).tolist() == [-1.0, 0.0]
    assert lunar.action({"x"}, low, high).dtype == np.float32
    car = KEY_MAPS["MountainCarContinuous-v0"]
    assert car.action({"right"}, np.array([-1.0]), np.array([1.0])).tolist() == [1.0]
    assert set(demonstrators.POINT_MAZES) <= set(KEY_MAPS)


def _play_until_saved(rec: TaskRecorder, episodes: int) -> None:
    for _ in range(5000):
        if len(rec.saved) >= episodes:
            return
        rec.tick()
    raise AssertionError("the episodes did not end")


def _replay(seed: int, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    env = demonstrators.make_env(LUNAR)
    obs, _ = env.reset(seed=seed)
    out, rewards = [obs], []
    for a in actions:
        obs, r, _, _, _ = env.step(a)
        out.append(obs)
        rewards.append(r)
    return np.array(out), np.array(rewards)


def test_episodes_are_saved_discarded_and_resumed(tmp_path, monkeypatch) -> None:
    data = tmp_path / "data"
    rec = TaskRecorder(LUNAR, ID, operator="tess", data_dir=data, seed=5, target=10_000,
                       wait_for_key=False)
    rec.key_down("up")
    for _ in range(10):  # ten steps on the main engine, then engines off until it lands
        rec.tick()
    rec.key_up("up")
    _play_until_saved(rec, 2)
    assert rec.saved[1].actions[0].tolist() == [-1.0, 0.0]
    rec.discard_last()
    rec.close()
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(data))
    ds = minari.load_dataset(ID)
    assert ds.total_episodes == 1
    ep = next(ds.iterate_episodes())
    assert np.all(ep.actions[:10] == [1.0, 0.0]) and np.all(ep.actions[10:] == [-1.0, 0.0])
    obs, rewards = _replay(5, ep.actions)
    np.testing.assert_array_equal(ep.observations, obs)
    np.testing.assert_array_equal(ep.rewards, rewards)

    again = TaskRecorder(LUNAR, ID, operator="tess", data_dir=data, seed=5, target=10_000,
                         wait_for_key=False)
    assert len(again.saved) == 1 and again.episode.seed == 6  # the next seed of the sequence
    _play_until_saved(again, 2)
    again.close()
    ds = minari.load_dataset(ID)
    episodes = list(ds.iterate_episodes())
    assert len(episodes) == 2
    np.testing.assert_array_equal(episodes[0].actions, ep.actions)
    np.testing.assert_array_equal(episodes[1].observations, _replay(6, episodes[1].actions)[0])
    meta = json.loads((data / ID / "data" / "metadata.json").read_text())["mixreplay"]
    assert meta["source"] == "human" and meta["operator"] == "tess"
    assert meta["env_id"] == LUNAR and meta["episode_seed"] == 5
    assert meta["episodes_written"] == 2
    assert not [p for p in data.iterdir() if ".partial-" in p.name]


def test_point_maze_keys_push_the_ball_and_the_maze_is_drawn(tmp_path) -> None:
    rec = TaskRecorder("PointMaze_UMaze-v3", "mixreplay/human-tess-umaze-v0", operator="tess",
                       data_dir=tmp_path, wait_for_key=True)
    x0 = rec.episode.obs[-1]["achieved_goal"][0]
    rec.tick()
    assert not rec.episode.rewards  # waits for the first key
    rec.key_down("right")
    for _ in range(15):
        rec.tick()
    assert rec.episode.obs[-1]["achieved_goal"][0] > x0
    frame = rec.frame()
    assert frame.shape == (5 * 48, 5 * 48, 3) and frame.dtype == np.uint8
    rec.close()


@pytest.mark.parametrize(("args", "message"), [
    (["--env", "CartPole-v1"], "--env CartPole-v1: no key map; tasks with one: "),
    (["--env", LUNAR, "--fps", "0"], "--fps: must be in (0, 240]"),
    (["--env", LUNAR, "--target", "0"], "--target: must be >= 1"),
    (["--env", LUNAR, "--dataset", "bad id"], "--dataset: dataset id 'bad id'"),
])
def test_record_env_refusals(tmp_path, capsys, args, message) -> None:
    assert main(["record", "--operator", "tess", "--data-dir", str(tmp_path / "d"),
                 *args]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1
    assert not (tmp_path / "d").exists()


def test_record_env_in_a_window(tmp_path, monkeypatch, capsys) -> None:
    from mixreplay.demos.recorder import HEADLESS_ENV

    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")
    monkeypatch.setenv(HEADLESS_ENV, "1")
    pygame.display.init()
    pygame.event.post(pygame.event.Event(pygame.KEYDOWN, key=pygame.K_LEFT))
    pygame.event.post(pygame.event.Event(pygame.KEYUP, key=pygame.K_LEFT))
    # One step on the left engine starts the episode; it ends when the lander comes
    # down; the target of one transition ends the recording there.
    assert main(["record", "--operator", "tess", "--env", LUNAR, "--target", "1", "--fps",
                 "240", "--data-dir", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "1 episodes" in out and str(tmp_path) in out
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    ds = minari.load_dataset("mixreplay/human-tess-lunarlandercontinuous-v0")
    assert ds.total_episodes == 1
