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


def _threefry_reference(key, counts):
    """Threefry-2x32, 20 rounds, in NumPy (Salmon et al. 2011; Random123's reference)."""
    rot = ((13, 15, 26, 6), (17, 29, 16, 24))
    k = [np.uint32(key[0]), np.uint32(key[1])]
    ks = [k[0], k[1], k[0] ^ k[1] ^ np.uint32(0x1BD11BDA)]
    x = [np.asarray(counts[0], np.uint32) + ks[0], np.asarray(counts[1], np.uint32) + ks[1]]
    with np.errstate(over="ignore"):
        for i in range(5):
            for r in rot[i % 2]:
                x[0] = x[0] + x[1]
                x[1] = ((x[1] << np.uint32(r)) | (x[1] >> np.uint32(32 - r))) ^ x[0]
            x[0] = x[0] + ks[(i + 1) % 3]
            x[1] = x[1] + ks[(i + 2) % 3] + np.uint32(i + 1)
    return x


def test_reference_threefry_gives_random123s_known_answers():
    for key, count, want in (((0, 0), (0, 0), (0x6B200159, 0x99BA4EFE)),
                             ((0xFFFFFFFF, 0xFFFFFFFF), (0xFFFFFFFF, 0xFFFFFFFF),
                              (0x1CB996FC, 0xBB002BE7)),
                             ((0x13198A2E, 0x03707344), (0x243F6A88, 0x85A308D3),
                              (0xC4923A9C, 0x483DF7A0))):
        assert [int(v) for v in _threefry_reference(key, count)] == list(want)


def test_cpu_threefry_is_unrolled_and_draws_the_reference_bits():
    """Importing mixreplay.rng lowers jax's Threefry on CPU without the rolled loop;
    split, fold_in and random bits stay the reference hash of jax's counters."""
    from jax.extend.core.primitives import threefry2x32_p

    import mixreplay.rng  # noqa: F401

    key = jax.random.PRNGKey(7)
    assert "while" not in jax.jit(lambda k: jax.random.split(k, 3)).lower(key).as_text()
    raw = np.asarray(key)
    ctr = np.arange(6, dtype=np.uint32)
    b1, b2 = jax.jit(lambda a, b: threefry2x32_p.bind(raw[0], raw[1], a, b))(
        np.zeros(6, np.uint32), ctr)
    r1, r2 = _threefry_reference(raw, (np.zeros(6, np.uint32), ctr))
    np.testing.assert_array_equal(b1, r1)
    np.testing.assert_array_equal(b2, r2)
    # split: the hash of counters (0, i); fold_in: of the seed words of the data
    split = np.asarray(jax.jit(lambda k: jax.random.split(k, 3))(key))
    s1, s2 = _threefry_reference(raw, (np.zeros(3, np.uint32), np.arange(3, dtype=np.uint32)))
    np.testing.assert_array_equal(split, np.stack([s1, s2], axis=1))
    folded = np.asarray(jax.jit(lambda k: jax.random.fold_in(k, 12345))(key))
    f1, f2 = _threefry_reference(raw, (np.uint32(0), np.uint32(12345)))
    assert folded.tolist() == [int(f1), int(f2)]
    bits = jax.jit(lambda k: jax.random.bits(k, (5,), "uint32"))(key)
    c1, c2 = _threefry_reference(raw, (np.zeros(5, np.uint32), np.arange(5, dtype=np.uint32)))
    np.testing.assert_array_equal(bits, c1 ^ c2)
