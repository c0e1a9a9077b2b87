"""The TD target of twin critics by hand: the smaller of the two target critics (TD3)."""

import jax
import jax.numpy as jnp
import numpy as np

from mixreplay.agent.ddpg import LearnerConfig, init_learner, q_values, td_target
from mixreplay.data.transition import SOURCE_SELF, Transition

OBS_DIM = 4


def _constant(params, value):
    """Critic parameters whose output is `value` for every input (zero kernels)."""

    def leaf(path, x):
        name = jax.tree_util.keystr(path)
        out_bias = "bias" in name and "Dense_1" in name  # output layer of one hidden layer
        return jnp.full_like(x, value) if out_bias else jnp.zeros_like(x)

    return jax.tree_util.tree_map_with_path(leaf, params)


def test_twin_critic_target_takes_the_minimum():
    cfg = LearnerConfig(hidden=(3,), batch_size=3, twin_critics=True)
    state = init_learner(jax.random.PRNGKey(0), OBS_DIM, cfg)
    one = jax.tree.map(lambda x: x[0], state.target_critic_params)
    # critic 0 says 2.0, critic 1 says -1.5 (and the other way round): min is -1.5
    for values in ((2.0, -1.5), (-1.5, 2.0)):
        twins = jax.tree.map(lambda a, b: jnp.stack([a, b]), _constant(one, values[0]),
                             _constant(one, values[1]))
        rng = np.random.default_rng(0)
        batch = Transition(
            obs=jnp.asarray(rng.normal(size=(3, OBS_DIM)), jnp.float32),
            action=jnp.asarray(rng.dirichlet(np.ones(5), size=3), jnp.float32),
            reward=jnp.asarray([-0.5, -1.0, -2.0], jnp.float32),
            next_obs=jnp.asarray(rng.normal(size=(3, OBS_DIM)), jnp.float32),
            terminated=jnp.asarray([True, False, False]),
            truncated=jnp.asarray([False, True, False]),
            source=jnp.full((3,), SOURCE_SELF, jnp.int8),
        )
        q = q_values(cfg, twins, batch.obs, batch.action)
        np.testing.assert_allclose(np.asarray(q), [[values[0]] * 3, [values[1]] * 3], rtol=1e-6)
        target = td_target(cfg, state.target_actor_params, twins, batch, jax.random.PRNGKey(1))
        np.testing.assert_allclose(np.asarray(target),
                                   [-0.5, -1.0 + 0.95 * -1.5, -2.0 + 0.95 * -1.5], rtol=1e-6)


def test_target_by_hand_with_a_real_critic_and_temperature():
    """r + gamma (1 - terminated) Q'(s', a'), a' = softmax((logits + Gumbel(key)) / T), per row
    (a critic whose value differs from row to row, a temperature other than 1)."""
    from mixreplay.agent.ddpg import actor_logits

    cfg = LearnerConfig(hidden=(8,), batch_size=4, temperature=0.5, gamma=0.9)
    state = init_learner(jax.random.PRNGKey(3), OBS_DIM, cfg)
    rng = np.random.default_rng(1)
    batch = Transition(
        obs=jnp.asarray(rng.normal(size=(4, OBS_DIM)), jnp.float32),
        action=jnp.asarray(rng.dirichlet(np.ones(5), size=4), jnp.float32),
        reward=jnp.asarray([-0.1, -0.2, -0.3, -0.4], jnp.float32),
        next_obs=jnp.asarray(rng.normal(size=(4, OBS_DIM)), jnp.float32),
        terminated=jnp.asarray([False, True, False, False]),
        truncated=jnp.asarray([False, False, True, False]),
        source=jnp.full((4,), SOURCE_SELF, jnp.int8),
    )
    key = jax.random.PRNGKey(7)
    logits = np.asarray(actor_logits(cfg, state.target_actor_params, batch.next_obs), np.float64)
    g = np.asarray(jax.random.gumbel(key, logits.shape, jnp.float32), np.float64)
    z = (logits + g) / 0.5
    a_next = np.exp(z - z.max(-1, keepdims=True))
    a_next /= a_next.sum(-1, keepdims=True)
    q_next = np.asarray(q_values(cfg, state.target_critic_params, batch.next_obs,
                                 jnp.asarray(a_next, jnp.float32)))[0]
    assert np.ptp(q_next) > 1e-3  # the rows differ
    want = np.asarray(batch.reward) + 0.9 * np.array([1, 0, 1, 1]) * q_next
    got = td_target(cfg, state.target_actor_params, state.target_critic_params, batch, key)
    np.testing.assert_allclose(np.asarray(got), want, rtol=1e-5, atol=1e-6)
