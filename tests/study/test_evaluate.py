"""Evaluation: reserved layout seeds, deterministic policy, per-layout figures."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mixreplay.agent.ddpg import LearnerConfig, act, init_learner
from mixreplay.env.core import MAX_LAYOUT_SEED, EnvParams, reset, reset_to_seed, step
from mixreplay.study.evaluate import eval_layout_seeds, evaluate

EP = EnvParams()
LC = LearnerConfig(hidden=(16, 16))


def test_eval_seeds_fixed_and_disjoint_from_training_draws():
    seeds = eval_layout_seeds(100)
    np.testing.assert_array_equal(seeds, eval_layout_seeds(100))
    assert seeds.dtype == np.int32 and len(np.unique(seeds)) == 100
    assert seeds.max() < 0  # training draws lie in [0, MAX_LAYOUT_SEED)
    # the training draw (env.core.reset) never produces a negative seed, even at the edges
    keys = jax.random.split(jax.random.PRNGKey(0), 2000)
    drawn = np.asarray(jax.jit(jax.vmap(lambda k: reset(k, EP)[1].layout_seed))(keys))
    assert drawn.min() >= 0 and drawn.max() < MAX_LAYOUT_SEED
    assert not set(drawn.tolist()) & set(seeds.tolist())
    # as PRNG keys, eval layouts use low words >= 2**31, training ones < 2**31
    low = np.asarray(jax.vmap(jax.random.PRNGKey)(jnp.asarray(seeds)))[:, 1]
    assert low.min() >= 2**31
    # offsets give disjoint ranges; the layouts themselves differ
    assert not set(eval_layout_seeds(50, offset=100).tolist()) & set(seeds.tolist())
    a = reset_to_seed(int(seeds[0]), EP)[1].obstacle_pos
    b = reset_to_seed(int(seeds[1]), EP)[1].obstacle_pos
    assert not np.allclose(a, b)
    with pytest.raises(ValueError, match="at least 1"):
        eval_layout_seeds(0)


def test_evaluate_matches_manual_rollout_of_deterministic_policy():
    params = init_learner(jax.random.PRNGKey(0), EP.obs_dim, LC).actor_params
    seeds = eval_layout_seeds(8)
    res = evaluate(params, seeds, EP, LC)
    again = evaluate(params, seeds, EP, LC)
    for x, y in zip(res, again, strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    assert res.success.shape == (8,)
    np.testing.assert_array_equal(res.layout_seed, seeds)
    act_j = jax.jit(lambda o: act(params, o, jax.random.PRNGKey(0), False, LC))
    step_j = jax.jit(lambda s, a: step(None, s, a, EP))
    for i in range(3):
        obs, state = reset_to_seed(int(seeds[i]), EP)
        total, steps, success = 0.0, 0, False
        for _ in range(EP.max_steps):
            obs, state, r, term, trunc, _ = step_j(state, act_j(obs))
            total += float(r)
            steps += 1
            if term or trunc:
                success = bool(term)
                break
        assert bool(res.success[i]) == success
        assert int(res.steps[i]) == steps
        np.testing.assert_allclose(float(res.episode_return[i]), total, rtol=1e-5)


def test_summary_figures():
    params = init_learner(jax.random.PRNGKey(1), EP.obs_dim, LC).actor_params
    res = evaluate(params, eval_layout_seeds(8), EP, LC)
    res = res._replace(success=jnp.array([True, False] * 4), steps=jnp.array([5, 25] * 4))
    assert res.success_rate() == 50.0
    assert res.mean_steps() == 5.0
    none = res._replace(success=jnp.zeros(8, bool))
    assert np.isnan(none.mean_steps())


def test_sampled_policy_is_seeded_and_differs_from_the_deterministic_one():
    params = init_learner(jax.random.PRNGKey(0), EP.obs_dim, LC).actor_params
    seeds = eval_layout_seeds(40)
    det = evaluate(params, seeds, EP, LC)
    a = evaluate(params, seeds, EP, LC, policy="sampled")
    b = evaluate(params, seeds, EP, LC, policy="sampled")
    for x, y in zip(a, b, strict=True):  # seeded: the same numbers again
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    np.testing.assert_array_equal(a.layout_seed, det.layout_seed)  # the same layouts
    assert not np.array_equal(np.asarray(a.episode_return), np.asarray(det.episode_return))
    with pytest.raises(ValueError, match="policy"):
        evaluate(params, seeds, EP, LC, policy="greedy")
