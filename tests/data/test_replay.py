"""JAX replay buffers: ring order, masks, uniform sampling, two-source mixing."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

from mixreplay.data.replay import (
    buffer_add,
    buffer_from_transitions,
    buffer_init,
    buffer_sample,
    buffer_to_transitions,
    sample_two_sources,
)
from mixreplay.data.transition import SOURCE_DEMO, SOURCE_SELF, Transition

OBS_DIM = 3


def _tr(values, source=SOURCE_SELF):
    """Transitions whose reward (and every obs entry) is `values`, to trace them."""
    v = np.asarray(values, np.float32)
    n = len(v)
    return Transition(
        obs=np.repeat(v[:, None], OBS_DIM, 1),
        action=np.zeros((n, 5), np.float32),
        reward=v,
        next_obs=np.repeat(v[:, None], OBS_DIM, 1) + 0.5,
        terminated=v % 2 == 0,
        truncated=np.zeros(n, bool),
        source=np.full(n, source, np.int8),
    )


def test_add_keeps_order_and_wraps():
    buf = buffer_init(5, OBS_DIM)
    buf = buffer_add(buf, _tr([1, 2, 3]))
    assert int(buf.size) == 3 and int(buf.pos) == 3
    np.testing.assert_array_equal(buffer_to_transitions(buf).reward, [1, 2, 3])
    buf = buffer_add(buf, _tr([4, 5, 6, 7]))
    assert int(buf.size) == 5 and int(buf.pos) == 2
    np.testing.assert_array_equal(np.asarray(buf.data.reward), [6, 7, 3, 4, 5])
    out = buffer_to_transitions(buf)
    np.testing.assert_array_equal(out.reward, [3, 4, 5, 6, 7])
    np.testing.assert_array_equal(out.obs[:, 0], out.reward)
    np.testing.assert_array_equal(out.terminated, out.reward % 2 == 0)
    assert out.source.dtype == np.int8 and out.terminated.dtype == np.bool_


def test_add_with_mask_and_overlong_batch():
    buf = buffer_init(4, OBS_DIM)
    mask = jnp.array([True, False, True, True, False])
    buf = buffer_add(buf, _tr([1, 2, 3, 4, 5]), mask)
    np.testing.assert_array_equal(buffer_to_transitions(buf).reward, [1, 3, 4])
    buf = buffer_add(buf, _tr(np.arange(10, 16)))  # 6 > capacity 4: newest 4 survive
    np.testing.assert_array_equal(buffer_to_transitions(buf).reward, [12, 13, 14, 15])
    assert int(buf.size) == 4
    # jittable with the mask traced
    add = jax.jit(buffer_add)
    b2 = add(buffer_init(4, OBS_DIM), _tr([7, 8]), jnp.array([False, True]))
    np.testing.assert_array_equal(buffer_to_transitions(b2).reward, [8])


def test_from_transitions_and_sample_valid_slots_only():
    buf = buffer_from_transitions(_tr([1, 2, 3]), capacity=10)
    assert buf.capacity == 10 and int(buf.size) == 3 and int(buf.pos) == 3
    batch = buffer_sample(jax.random.PRNGKey(0), buf, 3000)
    r = np.asarray(batch.reward)
    assert set(np.unique(r)) == {1.0, 2.0, 3.0}
    np.testing.assert_array_equal(np.asarray(batch.obs)[:, 0], r)  # rows stay together
    counts = np.bincount(r.astype(int))[1:]
    assert stats.chisquare(counts).pvalue > 1e-4
    with pytest.raises(ValueError, match="capacity"):
        buffer_from_transitions(_tr([1, 2, 3]), capacity=2)
    with pytest.raises(ValueError, match="at least 1"):
        buffer_init(0, OBS_DIM)


def _two():
    own = buffer_from_transitions(_tr(np.arange(0, 50), SOURCE_SELF))
    demo = buffer_from_transitions(_tr(np.arange(1000, 1030), SOURCE_DEMO))
    return own, demo


@pytest.mark.parametrize("mode", ["bernoulli", "exact"])
def test_two_sources_p0_p1_exact_and_flags_match_origin(mode):
    own, demo = _two()
    for p, expected in ((0.0, 0), (1.0, 512)):
        batch = sample_two_sources(jax.random.PRNGKey(1), own, demo, p, 512, mode)
        src = np.asarray(batch.source)
        assert int((src == SOURCE_DEMO).sum()) == expected
        from_demo = np.asarray(batch.reward) >= 1000
        np.testing.assert_array_equal(from_demo, src == SOURCE_DEMO)


def test_two_sources_bernoulli_counts_within_binomial_bounds():
    own, demo = _two()
    n, p = 20_000, 0.3
    sample = jax.jit(sample_two_sources, static_argnames=("batch_size", "mode"))
    for seed in range(3):
        batch = sample(jax.random.PRNGKey(seed), own, demo, p, batch_size=n, mode="bernoulli")
        k = int((np.asarray(batch.source) == SOURCE_DEMO).sum())
        lo, hi = stats.binom.ppf([1e-4, 1 - 1e-4], n, p)
        assert lo <= k <= hi, (k, lo, hi)
        np.testing.assert_array_equal(np.asarray(batch.reward) >= 1000,
                                      np.asarray(batch.source) == SOURCE_DEMO)


def test_two_sources_exact_and_vmapped_over_p():
    own, demo = _two()
    ps = jnp.array([0.0, 0.25, 0.5, 0.75, 1.0, 0.3])
    keys = jax.random.split(jax.random.PRNGKey(0), len(ps))
    batches = jax.vmap(lambda k, p: sample_two_sources(k, own, demo, p, 100, "exact"))(keys, ps)
    counts = (np.asarray(batches.source) == SOURCE_DEMO).sum(1)
    np.testing.assert_array_equal(counts, [0, 25, 50, 75, 100, 30])
    b = jax.vmap(lambda k, p: sample_two_sources(k, own, demo, p, 4000, "bernoulli"))(keys, ps)
    frac = (np.asarray(b.source) == SOURCE_DEMO).mean(1)
    assert frac[0] == 0.0 and frac[4] == 1.0
    np.testing.assert_allclose(frac, np.asarray(ps), atol=0.04)
    with pytest.raises(ValueError, match="mix mode"):
        sample_two_sources(keys[0], own, demo, 0.5, 10, "uniform")
