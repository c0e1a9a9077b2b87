"""Local Minari datasets (recorded here with minari.DataCollector) as demos or exploration."""

from __future__ import annotations

import json
import pickle
from types import SimpleNamespace

import gymnasium as gym
import numpy as np
import pytest
from _require import require_import

from mixreplay.data.datasets import DatasetError
from mixreplay.data.datasets.minari_source import (
    describe,
    load_minari_transitions,
    local_minari_ids,
)
from mixreplay.data.transition import SOURCE_DEMO, SOURCE_SELF, Transition
from mixreplay.tasks.gymnasium_task import GymnasiumTask, flatten_obs
from mixreplay.tasks.obstacle_nav import ObstacleNavTask
from mixreplay.tasks.spec import SuccessRule

require_import("Box2D", "needs Box2D (pip install -e '.[box2d]')")
require_import("gymnasium_robotics", "needs Gymnasium-Robotics (pip install -e '.[robotics]')")
from minari import DataCollector  # noqa: E402

pytestmark = pytest.mark.filterwarnings("ignore::UserWarning")

LANDER = "LunarLanderContinuous-v3"
MAZE = "PointMaze_UMaze-v3"


@pytest.fixture(autouse=True)
def minari_dir(tmp_path, monkeypatch):
    """Every dataset of a test lives in its own MINARI_DATASETS_PATH."""
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    return tmp_path / "minari"


def lander_heuristic(obs: np.ndarray) -> np.ndarray:
    from gymnasium.envs.box2d.lunar_lander import heuristic

    cfg = SimpleNamespace(unwrapped=SimpleNamespace(continuous=True))
    return np.asarray(heuristic(cfg, obs), np.float32)


def crash(obs: np.ndarray) -> np.ndarray:
    return np.array([-1.0, 0.0], np.float32)


def record(env: gym.Env, dataset_id: str, policies, *, flatten=None, record_infos=False,
           data_format="arrow"):
    """Run one episode per (seed, policy) in a DataCollector; return the dataset and what
    each step looked like from outside (flattened with `flatten`)."""
    collector = DataCollector(env, record_infos=record_infos, data_format=data_format)
    seen = []
    for seed, policy in policies:
        obs, _ = collector.reset(seed=seed)
        rows = {"obs": [], "action": [], "reward": [], "terminated": [], "truncated": []}
        done = False
        while not done:
            action = policy(obs)
            rows["obs"].append(flatten(obs) if flatten else np.asarray(obs, np.float32))
            obs, reward, term, trunc, _ = collector.step(action)
            rows["action"].append(action)
            rows["reward"].append(reward)
            rows["terminated"].append(term)
            rows["truncated"].append(trunc)
            done = term or trunc
        rows["last"] = flatten(obs) if flatten else np.asarray(obs, np.float32)
        seen.append(rows)
    dataset = collector.create_dataset(dataset_id, algorithm_name="test")
    collector.close()
    return dataset, seen


@pytest.mark.parametrize("data_format", ["arrow", "hdf5"])
def test_lander_episodes_in_order_with_terminated_and_truncated_apart(data_format,
                                                                      monkeypatch):
    task = GymnasiumTask(LANDER, max_steps=150)
    _, seen = record(task.make(), "test/lander-v0",
                     [(0, crash), (1, lander_heuristic), (2, crash)], data_format=data_format)

    def no_pickle(*args, **kwargs):
        raise AssertionError("a dataset was unpickled")

    for name in ("load", "loads", "Unpickler"):
        monkeypatch.setattr(pickle, name, no_pickle)
    tr, info = load_minari_transitions("test/lander-v0", task, source="demos")
    assert describe("test/lander-v0")["episodes"] == 3
    assert info["episodes"] == 3 and info["env_id"] == LANDER
    assert info["steps"] == tr.size == sum(len(s["reward"]) for s in seen)
    assert isinstance(tr, Transition)
    start = 0
    for s in seen:
        n = len(s["reward"])
        sl = slice(start, start + n)
        np.testing.assert_array_equal(tr.obs[sl], np.stack(s["obs"]))
        np.testing.assert_array_equal(tr.next_obs[sl], np.stack([*s["obs"][1:], s["last"]]))
        np.testing.assert_array_equal(tr.action[sl], np.stack(s["action"]))
        np.testing.assert_array_equal(tr.reward[sl], np.asarray(s["reward"], np.float32))
        np.testing.assert_array_equal(tr.terminated[sl], s["terminated"])
        np.testing.assert_array_equal(tr.truncated[sl], s["truncated"])
        start += n
    ends = [len(s["reward"]) for s in seen]
    assert seen[0]["terminated"][-1] and seen[1]["truncated"][-1] and not seen[1]["terminated"][-1]
    assert tr.terminated.sum() == 2 and tr.truncated.sum() == 1
    assert tr.truncated[ends[0] + ends[1] - 1]
    assert (tr.source == SOURCE_DEMO).all()
    for name, dtype in (("obs", np.float32), ("action", np.float32), ("reward", np.float32),
                        ("terminated", np.bool_), ("source", np.int8)):
        assert getattr(tr, name).dtype == dtype, name
    explore, _ = load_minari_transitions("test/lander-v0", task, source="exploration")
    assert (explore.source == SOURCE_SELF).all()
    np.testing.assert_array_equal(explore.obs, tr.obs)


def test_dict_observations_flatten_like_the_task(minari_dir):
    task = GymnasiumTask(MAZE, max_steps=40)
    space = task.observation_space

    def toward_goal(obs):
        return np.clip(3.0 * (obs["desired_goal"] - obs["achieved_goal"]), -1, 1) \
            .astype(np.float32)

    _, seen = record(task.make(), "test/maze-v0", [(0, toward_goal), (1, toward_goal),
                                                    (2, toward_goal)],
                     flatten=lambda o: flatten_obs(space, o), record_infos=True)
    tr, info = load_minari_transitions("test/maze-v0", task, source="demos",
                                       data_dir=minari_dir)
    assert tr.obs.shape == (120, 8)
    np.testing.assert_array_equal(tr.obs, np.concatenate([np.stack(s["obs"]) for s in seen]))
    assert local_minari_ids() == ["test/maze-v0"]
    summary = describe("test/maze-v0")
    assert summary["episodes"] == 3 and summary["steps"] == 120
    assert summary["mean_return"] == pytest.approx(
        np.mean([np.sum(s["reward"]) for s in seen]))
    # the same rule as the task's evaluation: info['success'] true at some step
    from mixreplay.tasks.gymnasium_task import evaluate_host

    evaluated = evaluate_host(task, lambda o: np.clip(3.0 * (o[:, 2:4] - o[:, 0:2]), -1, 1),
                              [0, 1, 2])
    assert summary["success_rate"] == pytest.approx(evaluated["success"].mean())
    by_return = describe("test/maze-v0", success=SuccessRule("return-at-least", threshold=1))
    assert by_return["success_rate"] == pytest.approx(
        np.mean([np.sum(s["reward"]) >= 1 for s in seen]))


def test_describe_without_the_info_key_has_no_success_rate():
    task = GymnasiumTask(LANDER, max_steps=60)
    record(task.make(), "test/lander-v1", [(0, crash)])
    assert describe("test/lander-v1")["success_rate"] is None
    assert describe("test/lander-v1", success=SuccessRule("terminated"))["success_rate"] == 1.0


def test_unknown_dataset_lists_the_local_ones():
    task = GymnasiumTask(LANDER, max_steps=30)
    record(task.make(), "test/lander-v0", [(0, crash)])
    with pytest.raises(DatasetError, match=r"'test/lander-v9': not found .*local datasets: "
                                           r"test/lander-v0"):
        load_minari_transitions("test/lander-v9", task, source="demos")
    with pytest.raises(DatasetError, match="local datasets: none"):
        load_minari_transitions("test/other-v0", task, source="demos", data_dir="/nonexistent")
    with pytest.raises(DatasetError, match=r"source: 'human', expected one of demos, "
                                           "exploration"):
        load_minari_transitions("test/lander-v0", task, source="human")


def test_other_env_id_is_refused():
    record(GymnasiumTask("Pendulum-v1", max_steps=20).make(), "test/pendulum-v0",
           [(0, lambda o: np.zeros(1, np.float32))])
    with pytest.raises(DatasetError, match=r"'test/pendulum-v0': env_spec.id: 'Pendulum-v1', "
                                           r"expected the task's id "
                                           r"'MountainCarContinuous-v0'"):
        load_minari_transitions("test/pendulum-v0", GymnasiumTask("MountainCarContinuous-v0"),
                                source="demos")


def test_other_spaces_are_refused():
    maze = GymnasiumTask(MAZE, max_steps=10)
    record(gym.wrappers.FlattenObservation(maze.make()), "test/flat-maze-v0",
           [(0, lambda o: np.zeros(2, np.float32))])
    with pytest.raises(DatasetError, match=r"'test/flat-maze-v0': observation_space: "
                                           r"Box\(.*\(8,\), float64\), expected the task's "
                                           r"Dict\("):
        load_minari_transitions("test/flat-maze-v0", maze, source="demos")
    lander = GymnasiumTask(LANDER, max_steps=10)
    record(gym.wrappers.RescaleAction(lander.make(), -0.5, 0.5), "test/rescaled-v0",
           [(0, lambda o: np.zeros(2, np.float32))])
    with pytest.raises(DatasetError, match=r"action_space: Box\(-0.5, 0.5, \(2,\), float32\), "
                                           r"expected the task's Box\(-1.0, 1.0"):
        load_minari_transitions("test/rescaled-v0", lander, source="exploration")


def test_dataset_without_actions_is_refused(minari_dir):
    task = GymnasiumTask(LANDER, max_steps=10)
    record(task.make(), "test/lander-v0", [(0, crash)])
    meta_file = minari_dir / "test" / "lander-v0" / "data" / "metadata.json"
    meta = json.loads(meta_file.read_text())
    del meta["action_space"]
    meta_file.write_text(json.dumps(meta))
    with pytest.raises(DatasetError, match=r"'test/lander-v0': action_space: missing"):
        load_minari_transitions("test/lander-v0", task, source="demos")


class NanReward(gym.Wrapper):
    """Rewards turn NaN from the `from_episode`-th episode on, at step 3."""

    def __init__(self, env, from_episode):
        super().__init__(env)
        self.episode, self.t, self.from_episode = -1, 0, from_episode

    def reset(self, **kwargs):
        self.episode += 1
        self.t = 0
        return self.env.reset(**kwargs)

    def step(self, action):
        obs, reward, term, trunc, info = self.env.step(action)
        self.t += 1
        if self.episode >= self.from_episode and self.t == 3:
            reward = float("nan")
        return obs, reward, term, trunc, info


def test_non_finite_values_name_the_field_and_first_episode():
    task = GymnasiumTask(LANDER, max_steps=10)
    record(NanReward(task.make(), from_episode=1), "test/nan-v0",
           [(0, crash), (1, crash), (2, crash)])
    with pytest.raises(DatasetError, match=r"'test/nan-v0': episode 1: rewards: non-finite"):
        load_minari_transitions("test/nan-v0", task, source="demos")


def test_jax_task_by_its_gymnasium_id():
    from mixreplay.env.registration import register_envs

    register_envs()
    rng = np.random.default_rng(0)
    record(gym.make("mixreplay/ObstacleNav-v0"), "test/nav-v0",
           [(s, lambda o: rng.uniform(size=5).astype(np.float32)) for s in range(2)])
    tr, info = load_minari_transitions("test/nav-v0", ObstacleNavTask(), source="exploration")
    assert tr.obs.shape[1] == ObstacleNavTask().obs_dim and tr.action.shape[1] == 5
    assert info["env_id"] == "mixreplay/ObstacleNav-v0" and info["episodes"] == 2
    with pytest.raises(DatasetError, match="env_spec.id: 'mixreplay/ObstacleNav-v0'"):
        load_minari_transitions("test/nav-v0", GymnasiumTask(LANDER), source="demos")
