"""The Box-action actor: squashed to the bounds, Gaussian exploration, TD3's smoothing."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from mixreplay.agent.ddpg import (
    LearnerConfig,
    act,
    init_learner,
    policy_action,
    squash,
    td_target,
    update,
)
from mixreplay.data.transition import Transition
from mixreplay.tasks.spec import KEYS_ACTION, ActionSpec

BOX = ActionSpec("box", 2, (-1.0, 0.0), (1.0, 4.0))


def _batch(n=64, obs_dim=3, seed=0):
    rng = np.random.default_rng(seed)
    return Transition(
        obs=rng.normal(size=(n, obs_dim)).astype(np.float32),
        action=np.stack([rng.uniform(-1, 1, n), rng.uniform(0, 4, n)], 1).astype(np.float32),
        reward=rng.normal(size=n).astype(np.float32),
        next_obs=rng.normal(size=(n, obs_dim)).astype(np.float32),
        terminated=np.zeros(n, bool), truncated=np.zeros(n, bool), source=np.zeros(n, np.int8))


def test_squash_maps_onto_the_box():
    out = squash(BOX, jnp.array([[-50.0, -50.0], [0.0, 0.0], [50.0, 50.0]]))
    np.testing.assert_allclose(out, [[-1, 0], [0, 2], [1, 4]], atol=1e-6)


def test_act_stays_in_bounds_and_noise_is_seeded():
    cfg = LearnerConfig(hidden=(16,), box_noise=0.5)
    state = init_learner(jax.random.PRNGKey(0), 3, cfg, BOX)
    assert state.action == BOX
    obs = jnp.asarray(_batch().obs)
    det = act(state.actor_params, obs, jax.random.PRNGKey(1), False, cfg, BOX)
    np.testing.assert_array_equal(det, policy_action(cfg, state.actor_params, obs, BOX))
    a = act(state.actor_params, obs, jax.random.PRNGKey(1), True, cfg, BOX)
    b = act(state.actor_params, obs, jax.random.PRNGKey(1), True, cfg, BOX)
    c = act(state.actor_params, obs, jax.random.PRNGKey(2), True, cfg, BOX)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c) and not np.array_equal(a, det)
    assert (np.asarray(a) >= np.array(BOX.low)).all() and (np.asarray(a) <= BOX.high).all()
    noise = np.asarray(a - det)
    # std 0.5 x half-range (1, 2), before clipping: the spread is of that size
    assert 0.2 < noise[:, 0].std() < 0.6 and 0.4 < noise[:, 1].std() < 1.2


def test_target_smoothing_noise_is_clipped():
    batch = _batch()
    cfg0 = LearnerConfig(hidden=(16,), gamma=0.9)
    cfg = LearnerConfig(hidden=(16,), gamma=0.9, box_target_noise=10.0, box_target_noise_clip=0.0)
    state = init_learner(jax.random.PRNGKey(0), 3, cfg0, BOX)
    plain = td_target(cfg0, state.target_actor_params, state.target_critic_params, batch,
                      jax.random.PRNGKey(3), BOX)
    clipped = td_target(cfg, state.target_actor_params, state.target_critic_params, batch,
                        jax.random.PRNGKey(3), BOX)
    np.testing.assert_allclose(plain, clipped, rtol=1e-6)  # clip 0: no smoothing at all
    noisy = td_target(LearnerConfig(hidden=(16,), gamma=0.9, box_target_noise=0.2), state.
                      target_actor_params, state.target_critic_params, batch,
                      jax.random.PRNGKey(3), BOX)
    assert not np.allclose(plain, noisy)


def test_box_actor_climbs_a_known_critic():
    """With the critic fitted to reward = -(a - target)^2 in one state, the actor's updates
    move its action towards the target (the deterministic policy gradient through tanh)."""
    spec = ActionSpec("box", 1, (-2.0,), (2.0,))
    cfg = LearnerConfig(hidden=(32, 32), lr=3e-3, gamma=0.0, batch_size=256, grad_clip=1e3,
                        logit_penalty=0.0)
    state = init_learner(jax.random.PRNGKey(0), 1, cfg, spec)
    rng = np.random.default_rng(0)
    n = 256
    actions = rng.uniform(-2, 2, (n, 1)).astype(np.float32)
    batch = Transition(obs=np.ones((n, 1), np.float32), action=actions,
                       reward=(-(actions[:, 0] - 1.2) ** 2).astype(np.float32),
                       next_obs=np.ones((n, 1), np.float32), terminated=np.ones(n, bool),
                       truncated=np.zeros(n, bool), source=np.zeros(n, np.int8))
    step = jax.jit(update)
    for i in range(600):
        state, _ = step(state, batch, jax.random.PRNGKey(i))
    a = float(policy_action(cfg, state.actor_params, jnp.ones((1, 1)), spec)[0, 0])
    assert abs(a - 1.2) < 0.15


def test_keys_learner_is_the_default():
    cfg = LearnerConfig(hidden=(8,))
    assert init_learner(jax.random.PRNGKey(0), 3, cfg).action == KEYS_ACTION
    assert "box_noise" not in cfg.to_dict()
    assert LearnerConfig(box_noise=0.3).to_dict()["box_noise"] == 0.3
