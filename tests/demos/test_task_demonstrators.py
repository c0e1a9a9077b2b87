"""The task demonstrators on the real environments: success on a few seeds against the
rates measured over many (docs/demonstrations.md), actions in the box, determinism."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from _require import require_import

require_import("Box2D", "needs Box2D (pip install -e '.[box2d]')")
require_import("mujoco", "needs MuJoCo (pip install -e '.[robotics]')")
require_import("gymnasium_robotics", "needs gymnasium-robotics (pip install -e '.[robotics]')")

from mixreplay.tasks import demonstrators  # noqa: E402
from mixreplay.tasks.demonstrators.point_maze import PointMazeWaypoint  # noqa: E402


def _episode(task_id: str, name: str, seed: int, noise: float = 0.0,
             flatten: bool = False) -> tuple[bool, float, np.ndarray]:
    """Play one episode: (success by the task's rule, return, the actions)."""
    env = demonstrators.make_env(task_id)
    policy = demonstrators.make(task_id, name, env, noise=noise)
    obs, info = env.reset(seed=seed)
    policy.reset(seed)
    ret, hit, actions = 0.0, bool(info.get("success", False)), []
    while True:
        a = policy(gym.spaces.flatten(env.observation_space, obs) if flatten else obs)
        assert a.dtype == np.float32 and a.shape == env.action_space.shape
        assert np.all(a >= env.action_space.low) and np.all(a <= env.action_space.high)
        actions.append(a)
        obs, r, terminated, truncated, info = env.step(a)
        ret += float(r)
        hit = hit or bool(info.get("success", False))
        if terminated or truncated:
            env.close()
            rule = demonstrators.SUCCESS[task_id]
            return rule.decide(terminated, ret, hit), ret, np.array(actions)


def test_every_task_is_registered_with_a_success_rule() -> None:
    demonstrators.register_robotics()
    for task_id, names in demonstrators.DEMONSTRATORS.items():
        assert task_id in gym.registry, task_id
        assert names and task_id in demonstrators.SUCCESS
        assert demonstrators.missing_extra(task_id) is None


def test_lunar_lander_heuristic_lands() -> None:
    # Measured: 99 of 100 seeds land (terminated with a return >= 200), mean return 280.
    results = [_episode("LunarLanderContinuous-v3", "heuristic", s) for s in range(5)]
    assert sum(ok for ok, _, _ in results) >= 4
    assert np.mean([r for _, r, _ in results]) > 200


def test_bipedal_walker_heuristic_walks_some_seeds() -> None:
    # Measured over 100 seeds: see docs/demonstrations.md; it falls on most, not on all.
    results = [_episode("BipedalWalker-v3", "heuristic", s) for s in range(8)]
    returns = np.array([r for _, r, _ in results])
    assert returns.max() >= 300  # at least one walk to the end among the first seeds
    assert np.all(returns > -150)  # a fall costs -100 plus the effort


def test_mountain_car_energy_pumping_reaches_the_flag() -> None:
    # Measured: 100 of 100 seeds terminate at the flag, in 80 steps on average.
    results = [_episode("MountainCarContinuous-v0", "energy", s) for s in range(5)]
    assert all(ok for ok, _, _ in results)
    assert all(len(a) < 120 for _, _, a in results)


@pytest.mark.parametrize("task_id", ["PointMaze_UMaze-v3", "PointMaze_Medium-v3"])
def test_point_maze_waypoint_reaches_the_goal(task_id: str) -> None:
    # Measured: 50 of 50 seeds reach the goal on every PointMaze maze.
    assert all(_episode(task_id, "waypoint", s)[0] for s in range(3))


def test_point_maze_flattened_observation_acts_alike() -> None:
    _, _, a = _episode("PointMaze_UMaze-v3", "waypoint", 3)
    _, _, b = _episode("PointMaze_UMaze-v3", "waypoint", 3, flatten=True)
    np.testing.assert_array_equal(a, b)


def test_point_maze_path_goes_round_the_u() -> None:
    env = demonstrators.make_env("PointMaze_UMaze-v3")
    policy = demonstrators.make("PointMaze_UMaze-v3", "waypoint", env)
    assert isinstance(policy, PointMazeWaypoint)
    # U_MAZE: free cells (1,1..3), (2,3), (3,1..3); from (1,1) to (3,1) around the wall.
    assert policy.path((1, 1), (3, 1)) == [(1, 1), (1, 2), (1, 3), (2, 3), (3, 3), (3, 2),
                                           (3, 1)]
    assert not policy.clear(env.unwrapped.maze.cell_rowcol_to_xy(np.array([1, 1])),
                            env.unwrapped.maze.cell_rowcol_to_xy(np.array([3, 1])))
    env.close()


def test_noise_is_seeded_and_bounded() -> None:
    task = "MountainCarContinuous-v0"
    _, _, clean = _episode(task, "energy", 0)
    _, _, a = _episode(task, "energy", 0, noise=0.5)
    _, _, b = _episode(task, "energy", 0, noise=0.5)
    _, _, c = _episode(task, "energy", 1, noise=0.5)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a[:20], clean[:20])
    assert not np.array_equal(a[:20], c[:20])
    assert set(np.unique(clean)) <= {-1.0, 1.0}


def test_bipedal_episodes_do_not_share_the_state_machine() -> None:
    first = _episode("BipedalWalker-v3", "heuristic", 2)[2]
    env = demonstrators.make_env("BipedalWalker-v3")
    policy = demonstrators.make("BipedalWalker-v3", "heuristic", env)
    for seed in (5, 2):  # another episode first, then seed 2 again on the same policy
        obs, _ = env.reset(seed=seed)
        policy.reset(seed)
        actions = []
        for _ in range(len(first)):
            actions.append(policy(obs))
            obs, _, terminated, truncated, _ = env.step(actions[-1])
            if terminated or truncated:
                break
    env.close()
    np.testing.assert_array_equal(np.array(actions), first)


def test_refusals() -> None:
    env = gym.make("MountainCarContinuous-v0")
    with pytest.raises(KeyError, match=r"has no demonstrator 'heuristic' \(it has: energy\)"):
        demonstrators.make("MountainCarContinuous-v0", "heuristic", env)
    with pytest.raises(ValueError, match="noise: must be a finite number >= 0"):
        demonstrators.make("MountainCarContinuous-v0", "energy", env, noise=-1.0)
    with pytest.raises(ValueError, match="no maze"):
        PointMazeWaypoint(env)
