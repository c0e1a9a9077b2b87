"""Prioritised replay: the draw against NumPy's inverse CDF, weights, write-back."""

import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mixreplay.data.priority import (
    BLOCK,
    PriorityConfig,
    PriorityState,
    priority_init,
    priority_sample,
    priority_update,
    union_transitions,
)
from mixreplay.data.transition import SOURCE_DEMO, SOURCE_SELF, Transition
from mixreplay.rng import fast_key


def _state(q: np.ndarray) -> PriorityState:
    rows = -(-len(q) // BLOCK)
    padded = np.zeros(rows * BLOCK, np.float32)
    padded[:len(q)] = q
    return PriorityState(jnp.asarray(padded))


def test_init_is_uniform_over_the_slots_and_pads_with_zeros():
    s = priority_init(70)
    q = np.asarray(s.q)
    assert q.shape == (3 * BLOCK,)
    assert (q[:70] == 1).all() and (q[70:] == 0).all()
    with pytest.raises(ValueError, match="at least 1 slot"):
        priority_init(0)


def test_draw_is_numpys_inverse_cdf_of_the_same_uniforms():
    rng = np.random.default_rng(0)
    q = rng.uniform(0.0, 3.0, 150).astype(np.float32)
    q[[3, 40, 41, 149]] = 0.0  # never drawn
    key = jax.random.PRNGKey(7)
    idx, _ = priority_sample(key, _state(q), 4096, 0.5)
    u = np.asarray(jax.random.uniform(fast_key(key), (4096,)), np.float64) * q.sum(
        dtype=np.float64)
    want = np.searchsorted(np.cumsum(q, dtype=np.float64), u, side="right")
    idx = np.asarray(idx)
    # float32 prefix sums may move a draw lying within rounding of a boundary
    assert np.mean(idx == want) > 0.999
    assert not np.isin(idx, [3, 40, 41, 149]).any()
    assert idx.max() < 150


def test_sampling_distribution_matches_the_priorities():
    q = np.array([1.0, 0.0, 2.0, 5.0, 0.5, 1.5] * 10, np.float32)
    draw = jax.jit(jax.vmap(lambda k: priority_sample(k, _state(q), 256, 0.0)[0]))
    idx = np.asarray(draw(jax.random.split(jax.random.PRNGKey(1), 400))).ravel()
    freq = np.bincount(idx, minlength=len(q)) / idx.size
    want = q / q.sum()
    assert freq[q == 0].sum() == 0
    se = np.sqrt(want * (1 - want) / idx.size)
    assert np.all(np.abs(freq - want) < 5 * se + 1e-12)


def test_importance_weights_are_max_normalised_per_batch():
    q = np.array([1.0, 2.0, 4.0, 8.0], np.float32)
    idx, w = priority_sample(jax.random.PRNGKey(3), _state(q), 64, 0.4)
    idx, w = np.asarray(idx), np.asarray(w)
    p = q[idx] / q.sum()
    raw = (len(q) * p) ** -0.4
    np.testing.assert_allclose(w, raw / raw.max(), rtol=1e-6)
    assert w.max() == 1.0
    # beta = 0: no correction
    assert (np.asarray(priority_sample(jax.random.PRNGKey(3), _state(q), 64, 0.0)[1]) == 1).all()


def test_update_sets_td_plus_eps_plus_demo_bonus_to_the_alpha():
    cfg = PriorityConfig(alpha=0.5, beta=0.4, eps=0.01, eps_demo=0.2)
    s = _state(np.ones(6, np.float32))
    idx = jnp.asarray([1, 4, 4, 2])
    td = jnp.asarray([0.99, 0.09, 0.5, 0.0])
    demo = jnp.asarray([True, False, False, True])
    q = np.asarray(priority_update(s, idx, td, demo, cfg).q)[:6]
    # slot 4 drawn twice: the larger of (0.09 + 0.01)^0.5 and (0.5 + 0.01)^0.5
    np.testing.assert_allclose(q, [1.0, 1.2 ** 0.5, 0.21 ** 0.5, 1.0, 0.51 ** 0.5, 1.0],
                               rtol=1e-6)


def test_union_marks_the_sources():
    def tr(n, src):
        return Transition(np.zeros((n, 3), np.float32), np.zeros((n, 5), np.float32),
                          np.arange(n, dtype=np.float32), np.zeros((n, 3), np.float32),
                          np.zeros(n, bool), np.zeros(n, bool), np.full(n, src, np.int8))
    u = union_transitions(tr(2, SOURCE_SELF), tr(3, SOURCE_DEMO))  # sources as given roles
    assert u.source.tolist() == [SOURCE_DEMO] * 2 + [SOURCE_SELF] * 3
    assert u.reward.tolist() == [0, 1, 0, 1, 2]


@pytest.mark.parametrize(("field", "value", "allowed"), [
    ("alpha", 1.5, "in [0, 1]"), ("beta", -0.1, "in [0, 1]"), ("eps", 0.0, "greater than 0"),
    ("eps_demo", -1.0, "0 or more")])
def test_bad_priority_settings_name_the_field(field, value, allowed):
    with pytest.raises(ValueError, match=rf"priority\.{field}: .*{re.escape(allowed)}"):
        PriorityConfig(**{field: value}).check()
