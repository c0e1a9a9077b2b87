"""Gymnasium tasks (the host kind): spec, refusals, flattening, evaluation, training episodes."""

from __future__ import annotations

from types import SimpleNamespace

import gymnasium as gym
import numpy as np
import pytest
from _require import require_import

from mixreplay.data.transition import SOURCE_SELF, Transition
from mixreplay.tasks.gymnasium_task import (
    KNOWN_SUCCESS,
    GymnasiumTask,
    evaluate_host,
    flatten_obs,
    flatten_obs_batch,
    known_success,
    run_host_episode,
)
from mixreplay.tasks.spec import SuccessRule, TaskError

require_import("Box2D", "needs Box2D (pip install -e '.[box2d]')")
require_import("gymnasium_robotics", "needs Gymnasium-Robotics (pip install -e '.[robotics]')")
require_import("mujoco", "needs MuJoCo (pip install -e '.[robotics]')")

LANDER = "LunarLanderContinuous-v3"


def lander_heuristic(obs: np.ndarray) -> np.ndarray:
    """Gymnasium's scripted lander (continuous), row by row."""
    from gymnasium.envs.box2d.lunar_lander import heuristic

    cfg = SimpleNamespace(unwrapped=SimpleNamespace(continuous=True))
    return np.stack([heuristic(cfg, row) for row in obs]).astype(np.float32)


def linear_policy(obs_dim: int, act_dim: int, seed: int = 0):
    w = np.random.default_rng(seed).normal(size=(obs_dim, act_dim)).astype(np.float32) * 0.3
    return lambda obs: np.tanh(obs @ w)


def test_spec_of_the_known_tasks():
    cases = {
        LANDER: (8, 2, 1000, SuccessRule("terminated-return-at-least", threshold=200.0)),
        "BipedalWalker-v3": (24, 4, 1600, SuccessRule("return-at-least", threshold=300.0)),
        "MountainCarContinuous-v0": (2, 1, 999, SuccessRule("terminated")),
        "Pendulum-v1": (3, 1, 200, SuccessRule("return-at-least", threshold=-200.0)),
        "PointMaze_UMaze-v3": (8, 2, 300, SuccessRule("info", key="success")),
    }
    for env_id, (obs_dim, dim, max_steps, rule) in cases.items():
        spec = GymnasiumTask(env_id).spec
        assert spec.kind == "host" and spec.id == env_id
        assert (spec.obs_dim, spec.action.dim, spec.max_steps) == (obs_dim, dim, max_steps)
        assert spec.action.kind == "box"
        assert spec.success == rule, env_id
    assert known_success("AntMaze_Medium-v5") == SuccessRule("info", key="success")
    assert all(known_success(p.replace("*", "X")) == r for p, r in KNOWN_SUCCESS)
    pend = GymnasiumTask("Pendulum-v1").spec
    assert (pend.action.low, pend.action.high) == ((-2.0,), (2.0,))


def test_given_rule_and_episode_limit_win():
    task = GymnasiumTask(LANDER, success=SuccessRule("terminated"), max_steps=40)
    assert task.spec.success == SuccessRule("terminated")
    assert task.spec.max_steps == 40
    env = task.make()
    assert env.spec.max_episode_steps == 40
    env.close()
    env = task.make(render_mode="rgb_array")
    env.reset(seed=0)
    assert env.render().shape == (400, 600, 3)
    env.close()
    # frozen and hashable: a static argument of jitted functions
    assert hash(task) == hash(GymnasiumTask(LANDER, success=SuccessRule("terminated"),
                                            max_steps=40))


def test_non_box_and_unbounded_actions_are_refused():
    with pytest.raises(ValueError, match=r"Discrete\(2\).*Box actions"):
        GymnasiumTask("CartPole-v1").spec  # noqa: B018
    with pytest.raises(TaskError, match=r"Discrete\(4\).*Box actions"):
        GymnasiumTask("LunarLander-v3").spec  # noqa: B018


class _ActionSpaceEnv(gym.Env):
    """A one-step environment with the action space it is given."""

    observation_space = gym.spaces.Box(-1.0, 1.0, (3,), np.float32)

    def __init__(self, action_space):  # no render_mode: make() must not pass None
        self.action_space = action_space

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return np.zeros(3, np.float32), {}

    def step(self, action):
        return np.zeros(3, np.float32), 0.0, True, False, {}


@pytest.mark.parametrize("name, space", [
    ("Unbounded", gym.spaces.Box(-np.inf, np.inf, (2,), np.float32)),
    ("HalfBounded", gym.spaces.Box(np.array([-1.0, 0.0]), np.array([1.0, np.inf]))),
    ("MultiBinary", gym.spaces.MultiBinary(3)),
])
def test_unbounded_and_other_action_spaces_are_refused(name, space):
    env_id = f"mixreplay-test/{name}Action-v0"
    if env_id not in gym.registry:
        gym.register(env_id, entry_point=lambda space=space: _ActionSpaceEnv(space),
                     max_episode_steps=5)
    with pytest.raises(TaskError, match=rf"{env_id}.*action space .*Box actions"):
        GymnasiumTask(env_id, success=SuccessRule("terminated")).spec  # noqa: B018
    bounded = "mixreplay-test/BoundedAction-v0"
    if bounded not in gym.registry:
        gym.register(bounded, entry_point=lambda: _ActionSpaceEnv(
            gym.spaces.Box(-2.0, 3.0, (2, 2), np.float32)), max_episode_steps=5)
    spec = GymnasiumTask(bounded, success=SuccessRule("terminated")).spec
    assert (spec.action.dim, spec.action.low, spec.action.high) == (4, (-2.0,) * 4, (3.0,) * 4)


def test_no_success_rule_says_how_to_give_one():
    with pytest.raises(TaskError, match=r"CarRacing-v3.*--success info:KEY \| terminated \| "
                                        r"return>=R \| terminated\+return>=R"):
        GymnasiumTask("CarRacing-v3").spec  # noqa: B018
    assert GymnasiumTask("CarRacing-v3", success=SuccessRule.parse("return>=900")).spec \
        .success.threshold == 900.0


def test_bad_episode_limit_is_refused():
    for bad in (0, -3, 2.5, True):
        with pytest.raises(TaskError, match="max_steps"):
            GymnasiumTask(LANDER, max_steps=bad)


def test_flatten_obs_dict_order_and_batches():
    task = GymnasiumTask("PointMaze_UMaze-v3")
    space = task.observation_space
    assert list(space.spaces) == ["achieved_goal", "desired_goal", "observation"]
    env = task.make()
    obs, _ = env.reset(seed=3)
    env.close()
    flat = flatten_obs(space, obs)
    assert flat.dtype == np.float32 and flat.shape == (8,)
    expected = np.concatenate([obs["achieved_goal"], obs["desired_goal"], obs["observation"]])
    np.testing.assert_array_equal(flat, expected.astype(np.float32))
    batch = {k: np.stack([v, v + 1.0]) for k, v in obs.items()}
    rows = flatten_obs_batch(space, batch, 2)
    np.testing.assert_array_equal(rows[0], flat)
    np.testing.assert_array_equal(rows[1], flatten_obs(space, {k: v + 1.0
                                                               for k, v in obs.items()}))
    box = gym.spaces.Box(-1, 1, (2, 3))
    x = np.arange(12, dtype=np.float32).reshape(2, 2, 3)
    np.testing.assert_array_equal(flatten_obs_batch(box, x, 2),
                                  np.stack([flatten_obs(box, x[0]), flatten_obs(box, x[1])]))
    tup = gym.spaces.Tuple((gym.spaces.Box(0, 1, (2,)), gym.spaces.Box(0, 1, (1,))))
    np.testing.assert_array_equal(flatten_obs(tup, (np.array([0.1, 0.2]), np.array([0.3]))),
                                  np.array([0.1, 0.2, 0.3], np.float32))


def test_evaluate_host_lands_with_the_heuristic_and_is_deterministic():
    task = GymnasiumTask(LANDER)
    seeds = [0, 1, 2, 3]
    result = evaluate_host(task, lander_heuristic, seeds)
    assert result["success"].dtype == np.bool_ and result["success"].all()
    assert (result["episode_return"] > 200).all()
    assert (result["steps"] < 1000).all() and (result["steps"] > 50).all()
    again = evaluate_host(task, lander_heuristic, seeds)
    for key in result:
        np.testing.assert_array_equal(result[key], again[key], err_msg=key)
    # each env is reset with its own seed: one seed alone gives its row of the batch
    single = evaluate_host(task, lander_heuristic, [2])
    for key in result:
        np.testing.assert_array_equal(single[key], result[key][2:3], err_msg=key)
    # a poor policy crashes: terminated, but below the solved return
    poor = evaluate_host(task, linear_policy(8, 2), seeds)
    assert not poor["success"].any() and (poor["episode_return"] < 200).all()


def test_evaluate_host_ignores_steps_after_an_episode_ended():
    # episodes of different lengths in one batch: each row equals its own single run
    task = GymnasiumTask(LANDER)
    policy = linear_policy(8, 2, seed=1)
    batch = evaluate_host(task, policy, [5, 6, 7])
    assert len(set(batch["steps"].tolist())) > 1
    for i, seed in enumerate([5, 6, 7]):
        env = task.make()
        ep = run_host_episode(env, task, seed, lambda obs, t: policy(obs[None])[0])
        env.close()
        assert ep.steps == batch["steps"][i]
        np.testing.assert_allclose(ep.episode_return, batch["episode_return"][i], rtol=1e-12)


def test_evaluate_host_info_success_on_the_maze():
    task = GymnasiumTask("PointMaze_UMaze-v3", max_steps=60)

    def toward_goal(obs):  # flattened: achieved_goal, desired_goal, observation
        return np.clip(3.0 * (obs[:, 2:4] - obs[:, 0:2]), -1, 1)

    result = evaluate_host(task, toward_goal, [0, 1, 2, 3])
    idle = evaluate_host(task, lambda obs: np.zeros((len(obs), 2), np.float32), [0, 1, 2, 3])
    assert result["success"].any()
    assert not idle["success"].any()
    # the maze goes on after the goal: a success's steps are those until it was reached,
    # a failure's the whole episode
    assert (result["steps"][result["success"]] < 60).all()
    assert (result["steps"][~result["success"]] == 60).all()


def test_evaluate_host_checks_the_policy_output():
    task = GymnasiumTask("Pendulum-v1")
    with pytest.raises(ValueError, match=r"shape \(2, 2\), expected \(2, 1\)"):
        evaluate_host(task, lambda obs: np.zeros((len(obs), 2)), [0, 1])
    with pytest.raises(ValueError, match="non-finite"):
        evaluate_host(task, lambda obs: np.full((len(obs), 1), np.nan), [0, 1])


def test_run_host_episode_is_deterministic_and_padded():
    task = GymnasiumTask(LANDER)
    spec = task.spec

    def policy_step(obs, t):
        return lander_heuristic(obs[None])[0] + np.float32(0.3 * np.sin(t))

    runs = []
    for _ in range(2):
        env = task.make()
        runs.append(run_host_episode(env, task, 11, policy_step))
        env.close()
    a, b = runs
    assert isinstance(a.transitions, Transition)
    for name, x, y in zip(Transition._fields, a.transitions, b.transitions, strict=True):
        np.testing.assert_array_equal(x, y, err_msg=name)
        assert x.shape[0] == spec.max_steps
    np.testing.assert_array_equal(a.active, b.active)
    assert (a.success, a.episode_return, a.steps) == (b.success, b.episode_return, b.steps)
    tr = a.transitions
    n = a.steps
    assert a.active[:n].all() and not a.active[n:].any()
    assert tr.terminated[n - 1] and not tr.terminated[: n - 1].any()
    assert not tr.truncated.any()
    np.testing.assert_array_equal(tr.next_obs[: n - 1], tr.obs[1:n])
    assert (tr.source == SOURCE_SELF).all()
    assert not tr.obs[n:].any() and not tr.reward[n:].any()
    assert (np.abs(tr.action[:n]) <= 1.0).all()  # clipped to the bounds
    assert a.episode_return == pytest.approx(float(tr.reward[:n].astype(np.float64).sum()),
                                             rel=1e-5)
    # the same env reused gives the same episode again
    env = task.make()
    run_host_episode(env, task, 3, policy_step)
    again = run_host_episode(env, task, 11, policy_step)
    env.close()
    np.testing.assert_array_equal(again.transitions.obs, a.transitions.obs)


def test_run_host_episode_truncates_at_the_limit():
    task = GymnasiumTask("Pendulum-v1", max_steps=30)
    env = task.make()
    ep = run_host_episode(env, task, 0, lambda obs, t: np.zeros(1, np.float32))
    env.close()
    assert ep.steps == 30 and ep.active.all()
    assert ep.transitions.truncated[-1] and not ep.transitions.truncated[:-1].any()
    assert not ep.transitions.terminated.any()
    assert ep.success == (ep.episode_return >= -200.0)


def test_info_success_steps_count_until_the_goal_is_first_reached():
    """PointMaze goes on after the goal: a successful episode's steps are those until
    info['success'] was first true, as a plain rollout of the same policy and seed shows."""
    from mixreplay.tasks import demonstrators
    from mixreplay.tasks.gymnasium_task import evaluate_host
    from mixreplay.tasks.registry import get_task

    task_id, seeds = "PointMaze_UMaze-v3", [5, 6]
    task = get_task(task_id)
    env = demonstrators.make_env(task_id)
    pols = [demonstrators.make(task_id, "waypoint", env) for _ in seeds]
    for p, s in zip(pols, seeds, strict=True):
        p.reset(s)
    result = evaluate_host(task, lambda obs: np.stack([p(o) for p, o in zip(pols, obs,
                                                                              strict=True)]),
                           seeds)
    first = []
    for s in seeds:
        one = demonstrators.make(task_id, "waypoint", env)
        one.reset(s)
        obs, _ = env.reset(seed=s)
        for t in range(1, task.spec.max_steps + 1):
            obs, _, _, _, info = env.step(one(obs))
            if info["success"]:
                first.append(t)
                break
    assert result["success"].all()
    assert result["steps"].tolist() == first
    assert max(first) < task.spec.max_steps
