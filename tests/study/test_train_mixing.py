"""The training loop under the mixing axis: schedules, prioritised replay, resume."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mixreplay.agent.ddpg import LearnerConfig, init_learner, update
from mixreplay.data.priority import PriorityConfig, union_transitions
from mixreplay.data.replay import buffer_from_transitions, buffer_sample
from mixreplay.data.schedule import RatioSchedule
from mixreplay.data.transition import SOURCE_DEMO, SOURCE_SELF, Transition
from mixreplay.env.core import EnvParams
from mixreplay.study.training_loop import (
    TrainConfig,
    init_train,
    load_train_state,
    save_train_state,
    train_episodes,
)

EP = EnvParams()
LC = LearnerConfig(hidden=(16, 16), batch_size=32)


def _transitions(n: int, source: int, seed: int) -> Transition:
    rng = np.random.default_rng(seed)
    return Transition(
        rng.normal(size=(n, EP.obs_dim)).astype(np.float32),
        np.eye(5, dtype=np.float32)[rng.integers(0, 5, n)],
        -rng.uniform(0, 1, n).astype(np.float32),
        rng.normal(size=(n, EP.obs_dim)).astype(np.float32),
        rng.uniform(size=n) < 0.1, np.zeros(n, bool), np.full(n, source, np.int8))


DEMOS, OWN = _transitions(60, SOURCE_DEMO, 0), _transitions(140, SOURCE_SELF, 1)
TC_PRIORITY = TrainConfig(episodes=6, mode="fixed", updates_per_episode=2, checkpoint_every=3,
                          priority=PriorityConfig(alpha=0.6, beta=0.4, eps=1e-3,
                                                  eps_demo=0.5))


def _priority_state(tc=TC_PRIORITY, lc=LC):
    return init_train(jax.random.PRNGKey(0), tc, lc, EP,
                      buffer_from_transitions(union_transitions(DEMOS, OWN)))


def _equal(a, b) -> bool:
    la, lb = jax.tree.leaves(a), jax.tree.leaves(b)
    return len(la) == len(lb) and all(np.array_equal(np.asarray(x), np.asarray(y),
                                                     equal_nan=True) for x, y in zip(la, lb,
                                                                                     strict=True))


def test_weights_of_one_give_the_unweighted_update_and_the_td_errors():
    learner = init_learner(jax.random.PRNGKey(0), EP.obs_dim, LC)
    batch = buffer_sample(jax.random.PRNGKey(1), buffer_from_transitions(OWN), 32)
    plain, m0 = update(learner, batch, jax.random.PRNGKey(2))
    weighted, m1 = update(learner, batch, jax.random.PRNGKey(2), jnp.ones(32))
    assert _equal(plain, weighted)
    assert float(m0["critic_loss"]) == float(m1["critic_loss"])
    assert "td_abs" not in m0
    assert m1["td_abs"].shape == (32,) and float(jnp.min(m1["td_abs"])) >= 0
    # the mean squared TD error is the unweighted critic loss
    assert float(jnp.mean(m1["td_abs"] ** 2)) == pytest.approx(float(m0["critic_loss"]),
                                                               rel=1e-5)
    # weights scale each sample's share of the loss
    w = jnp.zeros(32).at[0].set(1.0)
    _, m2 = update(learner, batch, jax.random.PRNGKey(2), w)
    assert float(m2["critic_loss"]) == pytest.approx(float(m1["td_abs"][0]) ** 2 / 32, rel=1e-5)


def _critic_np(params, obs, action):
    """Q(s, a) of one critic in NumPy float64: the Dense ReLU layers, then the linear output."""
    layers = params["params"]["MLP_0"]
    x = np.concatenate([obs, action], axis=-1).astype(np.float64)
    names = sorted(layers, key=lambda n: int(n.split("_")[1]))
    for i, name in enumerate(names):
        x = x @ np.asarray(layers[name]["kernel"], np.float64) + np.asarray(
            layers[name]["bias"], np.float64)
        if i < len(names) - 1:
            x = np.maximum(x, 0.0)
    return x[..., 0]


# A hand-made buffer of 8 demonstrations and 24 own transitions, every one terminal, so
# each TD target is the reward alone and the TD errors are Q(s, a) - r.
_HAND = Transition.concatenate([
    _transitions(8, SOURCE_DEMO, 5)._replace(
        reward=np.linspace(-1.0, 0.5, 8, dtype=np.float32), terminated=np.ones(8, bool)),
    _transitions(24, SOURCE_SELF, 6)._replace(
        reward=np.linspace(-2.0, 1.0, 24, dtype=np.float32), terminated=np.ones(24, bool))])
_ONE_UPDATE = TrainConfig(episodes=1, mode="fixed", updates_per_episode=1, checkpoint_every=1,
                          priority=PriorityConfig(alpha=1.0, beta=0.4, eps=1e-3, eps_demo=0.5))


def _written_back(twin: bool):
    """(priorities after one prioritised update, the TD errors of every critic before it
    (num_critics, N), the demonstration bonus per slot) on the hand-made buffer."""
    lc = dataclasses.replace(LC, twin_critics=twin)
    state = init_train(jax.random.PRNGKey(3), _ONE_UPDATE, lc, EP, buffer_from_transitions(_HAND))
    critics = state.learner.critic_params
    per_critic = ([jax.tree.map(lambda a, k=k: a[k], critics) for k in range(2)] if twin
                  else [critics])
    td = np.stack([_critic_np(c, _HAND.obs, _HAND.action) - _HAND.reward for c in per_critic])
    bonus = 0.5 * (_HAND.source == SOURCE_DEMO)
    after, _ = train_episodes(state, 1)
    return np.asarray(after.priorities.q)[:_HAND.size], td, bonus


def test_twin_critics_write_back_the_larger_of_their_two_td_errors():
    q, td, bonus = _written_back(twin=True)
    drawn = q != 1.0  # slots the one batch drew (the others keep q = 1)
    assert 10 <= drawn.sum() < _HAND.size
    # alpha = 1: q = max(|delta_1|, |delta_2|) + eps (+ eps_demo for demonstrations)
    expected = np.max(np.abs(td), axis=0) + 1e-3 + bonus
    np.testing.assert_allclose(q[drawn], expected[drawn], rtol=1e-5)
    # the second critic's error is the larger on some drawn slots and the smaller on others,
    # so neither critic's error alone is what was written
    second_larger = np.abs(td[1]) > np.abs(td[0])
    assert second_larger[drawn].any() and (~second_larger[drawn]).any()
    assert not np.allclose(q[drawn], (np.abs(td[0]) + 1e-3 + bonus)[drawn], rtol=1e-3)


def test_a_single_critic_writes_back_its_own_td_error():
    q, td, bonus = _written_back(twin=False)
    drawn = q != 1.0
    assert 10 <= drawn.sum() < _HAND.size
    np.testing.assert_allclose(q[drawn], (np.abs(td[0]) + 1e-3 + bonus)[drawn], rtol=1e-5)


def test_priority_moves_priorities_logs_the_realised_fraction_and_resumes_bit_for_bit(
        tmp_path):
    whole, log = train_episodes(_priority_state(), 6)
    q = np.asarray(whole.priorities.q)[:200]
    assert (q != 1.0).sum() > 0  # drawn slots took |TD| + eps (+ eps_demo)
    frac = np.asarray(log.demo_fraction)
    assert frac.shape == (6,) and np.all((0 <= frac) & (frac <= 1))
    assert np.all(frac * 32 * 2 == np.round(frac * 32 * 2))  # fractions of 2 batches of 32
    first, _ = train_episodes(_priority_state(), 3)
    path = tmp_path / "state.msgpack"
    save_train_state(path, first.replace(buffer=None))
    template = _priority_state().replace(buffer=None)
    restored = load_train_state(path, template).replace(buffer=_priority_state().buffer)
    assert _equal(restored.priorities, first.priorities)
    resumed, log2 = train_episodes(restored, 3)
    assert _equal(resumed, whole)
    np.testing.assert_array_equal(np.asarray(log2.demo_fraction), frac[3:])


def test_demonstration_bonus_raises_the_demonstration_share():
    def share(eps_demo):
        tc = dataclasses.replace(TC_PRIORITY, episodes=20, updates_per_episode=4,
                                 priority=PriorityConfig(alpha=1.0, beta=1.0, eps=1e-3,
                                                         eps_demo=eps_demo))
        _, log = train_episodes(_priority_state(tc), 20)
        return float(np.mean(np.asarray(log.demo_fraction)[10:]))

    assert share(5.0) > share(0.0) + 0.2


def test_schedule_sets_p_per_episode_exactly():
    sched = RatioSchedule("steps", episodes=(0, 2, 4), p=(1.0, 0.25, 0.0))
    tc = TrainConfig(episodes=6, mode="fixed", batch_mixing="exact", updates_per_episode=1,
                     checkpoint_every=3, ratio_schedule=sched)
    state = init_train(jax.random.PRNGKey(0), tc, LC, EP, buffer_from_transitions(OWN),
                       buffer_from_transitions(DEMOS), 0.5)
    _, log = train_episodes(state, 6)
    np.testing.assert_array_equal(np.asarray(log.demo_fraction), [1, 1, 0.25, 0.25, 0, 0])
    lin = dataclasses.replace(tc, episodes=5, ratio_schedule=RatioSchedule(
        "linear", p0=0.75, p1=0.25))
    state = init_train(jax.random.PRNGKey(0), lin, LC, EP, buffer_from_transitions(OWN),
                       buffer_from_transitions(DEMOS), 0.5)
    _, log = train_episodes(state, 5)
    # round(p x 32) demonstrations per batch: p = 0.75, 0.625, 0.5, 0.375, 0.25
    np.testing.assert_array_equal(np.asarray(log.demo_fraction) * 32, [24, 20, 16, 12, 8])


def test_train_config_refuses_what_the_mixings_do_not_support():
    with pytest.raises(ValueError, match="TrainConfig.priority"):
        TrainConfig(mode="online", priority=PriorityConfig()).validate()
    with pytest.raises(ValueError, match="TrainConfig.ratio_schedule"):
        TrainConfig(mode="fixed", ratio_schedule=RatioSchedule("linear", p0=1, p1=0)).validate()
    # unset, they stay out of the metadata written with datasets
    assert "priority" not in TrainConfig().to_dict()
    assert "ratio_schedule" not in TrainConfig().to_dict()
