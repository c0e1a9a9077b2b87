"""gymnax's MountainCarContinuous and Pendulum as JAX tasks: the same dynamics as gymnax,
the time limit as truncation, success by the task's rule, and a whole training run."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from _require import require_import

gymnax = require_import("gymnax", "needs gymnax (pip install -e '.[gymnax]')")

from mixreplay.agent.ddpg import LearnerConfig  # noqa: E402
from mixreplay.study.evaluate import eval_layout_seeds, evaluate  # noqa: E402
from mixreplay.study.training_loop import TrainConfig, init_train, train_episodes  # noqa: E402
from mixreplay.tasks.gymnax_tasks import MountainCarContinuousTask, PendulumTask  # noqa: E402
from mixreplay.tasks.registry import get_task  # noqa: E402


def test_spec_from_gymnax_spaces():
    spec = MountainCarContinuousTask().spec
    assert (spec.id, spec.kind, spec.obs_dim, spec.max_steps) == (
        "gymnax/MountainCarContinuous-v0", "jax", 2, 999)
    assert (spec.action.kind, spec.action.dim, spec.action.low, spec.action.high) == (
        "box", 1, (-1.0,), (1.0,))
    assert PendulumTask().spec.action.high == (2.0,)
    assert get_task("gymnax/Pendulum-v1") == PendulumTask()


def test_step_is_gymnax_step_env_without_reset():
    task = MountainCarContinuousTask()
    env, params = gymnax.make("MountainCarContinuous-v0")
    key = jax.random.PRNGKey(3)
    obs, state = task.reset(key)
    ref_obs, ref_state = env.reset_env(key, params)
    np.testing.assert_array_equal(obs, ref_obs)
    for t in range(5):
        action = jnp.array([0.7 if t % 2 else -0.3], jnp.float32)
        out = task.step(key, state, action)
        ref_obs, ref_state, ref_reward, ref_done, _ = env.step_env(key, ref_state, action, params)
        np.testing.assert_array_equal(out.obs, ref_obs)
        assert float(out.reward) == float(ref_reward)
        assert bool(out.terminated) == bool(ref_done)
        state = out.state


def test_time_limit_truncates_and_the_flag_terminates():
    task = MountainCarContinuousTask()
    _, state = task.reset(jax.random.PRNGKey(0))
    late = state.replace(time=998)
    out = task.step(jax.random.PRNGKey(0), late, jnp.zeros(1))
    assert bool(out.truncated) and not bool(out.terminated) and not bool(out.success)
    at_flag = state.replace(position=jnp.float32(0.44), velocity=jnp.float32(0.05))
    out = task.step(jax.random.PRNGKey(0), at_flag, jnp.ones(1))
    assert bool(out.terminated) and bool(out.success) and not bool(out.truncated)


def _energy(obs):
    return jnp.where(obs[1] >= 0, 1.0, -1.0)[None]


def test_evaluation_success_by_rule():
    """A hand-made energy-pumping actor is not available as network parameters, so the
    rule is checked on the episode the evaluation scans: a random network never reaches
    the flag in 999 steps on MountainCar (success 0) and its Pendulum return decides
    Pendulum's success (return >= -200)."""
    cfg = LearnerConfig(hidden=(8,))
    seeds = eval_layout_seeds(4)
    for task in (MountainCarContinuousTask(), PendulumTask()):
        state = init_train(jax.random.PRNGKey(1), TrainConfig(episodes=1), cfg, task)
        res = evaluate(state.learner.actor_params, seeds, task, cfg)
        rule = task.spec.success
        expected = [rule.decide(False, float(r), False) if rule.kind == "return-at-least"
                    else False for r in np.asarray(res.episode_return)]
        assert np.asarray(res.success).tolist() == expected
        assert (np.asarray(res.steps) == task.spec.max_steps).all()


def test_training_run_on_a_jax_task_is_one_jitted_function():
    """Online TD3 on Pendulum for a few episodes: the buffer fills, updates run, and a run
    split in two chunks equals one run of both, bit for bit."""
    task = PendulumTask()
    cfg = LearnerConfig(hidden=(16, 16), lr=1e-3, gamma=0.99, batch_size=32, twin_critics=True,
                        policy_delay=2, box_target_noise=0.2, logit_penalty=0.0)
    tc = TrainConfig(episodes=4, updates_per_episode=3, learning_starts=100,
                     buffer_capacity=1000, mode="online")
    s0 = init_train(jax.random.PRNGKey(5), tc, cfg, task)
    whole, log = train_episodes(s0, 4)
    half, _ = train_episodes(s0, 2)
    split, log2 = train_episodes(half, 2)
    assert int(whole.buffer.size) == 800 and int(whole.updates) == 12
    for a, b in zip(jax.tree.leaves(whole.learner), jax.tree.leaves(split.learner), strict=True):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(log.episode_return[2:], log2.episode_return)
    assert np.isfinite(np.asarray(log.critic_loss)).all()
