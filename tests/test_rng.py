"""mixreplay.rng: the unrolled Threefry draws exactly jax.random's bits, so nothing changes."""

import jax
import numpy as np
import pytest

from mixreplay.rng import fast_key


@pytest.mark.parametrize("shape", [(), (7,), (1024,), (3, 5)])
def test_fast_key_draws_the_same_bits_as_jax_random(shape):
    for seed in range(3):
        key = jax.random.split(jax.random.PRNGKey(seed))[1]
        for dtype in ("uint8", "uint16", "uint32"):
            np.testing.assert_array_equal(
                jax.random.bits(fast_key(key), shape, dtype), jax.random.bits(key, shape, dtype)
            )
        np.testing.assert_array_equal(
            jax.jit(lambda k: jax.random.gumbel(fast_key(k), shape))(key),
            jax.random.gumbel(key, shape),
        )
        np.testing.assert_array_equal(
            jax.random.randint(fast_key(key), shape, 0, 99_999),
            jax.random.randint(key, shape, 0, 99_999),
        )


def test_fast_key_under_vmap_keeps_each_key_and_never_equals_another():
    keys = jax.random.split(jax.random.PRNGKey(4), 3)
    fast = jax.vmap(lambda k: jax.random.uniform(fast_key(k), (16,)))(keys)
    plain = jax.vmap(lambda k: jax.random.uniform(k, (16,)))(keys)
    np.testing.assert_array_equal(fast, plain)
    assert not np.array_equal(fast[0], fast[1])
