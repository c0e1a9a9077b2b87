"""The networks' hand-written backward passes against jax's own: the ReLU's gradient bit
for bit, the sliced weight gradient to float32 rounding, and whole updates at the
study's batch size giving the same parameters bit for bit as with jax's ReLU."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mixreplay.agent.networks as networks
from mixreplay.agent.ddpg import LearnerConfig, init_learner, update
from mixreplay.data.transition import Transition


def test_relu_value_and_gradient_equal_jax_relu_bit_for_bit():
    x = jax.random.normal(jax.random.PRNGKey(0), (257, 33))
    # exact zeros, signed zeros and tiny values are where a mask could differ
    x = x.at[0, :5].set(jnp.array([0.0, -0.0, 1e-45, -1e-45, 3.0]))
    g = jax.random.normal(jax.random.PRNGKey(1), x.shape)
    ours, ours_vjp = jax.vjp(networks.relu, x)
    ref, ref_vjp = jax.vjp(jax.nn.relu, x)
    np.testing.assert_array_equal(np.asarray(ours), np.asarray(ref))
    (g_ours,), (g_ref,) = ours_vjp(g), ref_vjp(g)
    g_ours, g_ref = np.asarray(g_ours), np.asarray(g_ref)
    # equal up to the sign of zero (g * 0 may be -0.0 where jax selects +0.0): adding
    # +0.0 maps -0.0 to +0.0 and leaves every other value as it is
    np.testing.assert_array_equal(g_ours + 0.0, g_ref + 0.0)
    xs = np.asarray(x)
    assert np.all(g_ours[xs <= 0] == 0)
    # XLA:CPU flushes subnormals, so 1e-45 counts as 0 for both; normal positives pass g
    np.testing.assert_array_equal(g_ours[xs > 1e-30], np.asarray(g)[xs > 1e-30])


@pytest.mark.parametrize("n", [1024, 12])  # sliced (8 x 128 rows) and plain
def test_weight_gradient_is_x_transpose_dy(n):
    x = jax.random.normal(jax.random.PRNGKey(2), (n, 27))
    dy = jax.random.normal(jax.random.PRNGKey(3), (n, 5))
    ref = np.asarray(x, np.float64).T @ np.asarray(dy, np.float64)
    np.testing.assert_allclose(np.asarray(networks._weight_grad(x, dy)), ref,
                               rtol=1e-5, atol=1e-4)
    _, vjp = jax.vjp(networks.matmul, x, jnp.ones((27, 5)))
    gx, gw = vjp(dy)
    np.testing.assert_allclose(np.asarray(gw), ref, rtol=1e-5, atol=1e-4)
    np.testing.assert_allclose(np.asarray(gx), np.asarray(dy) @ np.ones((5, 27)),
                               rtol=1e-5, atol=1e-5)


def _batch(key, n, obs_dim):
    k = jax.random.split(key, 5)
    return Transition(
        obs=jax.random.normal(k[0], (n, obs_dim)),
        action=jax.nn.softmax(jax.random.normal(k[1], (n, 5))),
        reward=jax.random.normal(k[2], (n,)),
        next_obs=jax.random.normal(k[3], (n, obs_dim)),
        terminated=jax.random.bernoulli(k[4], 0.1, (n,)),
        truncated=jnp.zeros((n,), bool),
        source=jnp.arange(n, dtype=jnp.int8) % 2,
    )


def _train(n_updates=4, n=1024, obs_dim=22):
    cfg = LearnerConfig(batch_size=n)
    state = init_learner(jax.random.PRNGKey(4), obs_dim, cfg)
    batches = [_batch(k, n, obs_dim) for k in jax.random.split(jax.random.PRNGKey(5), n_updates)]
    # a new function each call, so the update is traced again with the ReLU in place now
    step = jax.jit(lambda s, b, k: update(s, b, k))
    for i, b in enumerate(batches):
        state, _ = step(state, b, jax.random.fold_in(jax.random.PRNGKey(6), i))
    return state


def test_updates_with_our_relu_equal_updates_with_jax_relu(monkeypatch):
    ours = _train()
    monkeypatch.setattr(networks, "relu", jax.nn.relu)
    ref = _train()
    leaves = jax.tree.leaves((ours.actor_params, ours.critic_params,
                              ours.target_actor_params, ours.target_critic_params))
    ref_leaves = jax.tree.leaves((ref.actor_params, ref.critic_params,
                                  ref.target_actor_params, ref.target_critic_params))
    assert len(leaves) == len(ref_leaves) == 24
    for a, b in zip(leaves, ref_leaves, strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    # and training moved the parameters (the comparison is not of two untouched inits)
    init = init_learner(jax.random.PRNGKey(4), 22, LearnerConfig())
    assert not np.array_equal(np.asarray(init.actor_params["params"]["MLP_0"]["Dense_1"]["kernel"]),
                              np.asarray(ours.actor_params["params"]["MLP_0"]["Dense_1"]["kernel"]))
