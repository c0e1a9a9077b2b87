"""Threefry random bits without the CPU slow path: the same bits as `jax.random`, faster.

Importing this module makes jax lower its Threefry hash on CPU as on every other
platform, unrolled (`unroll_threefry_on_cpu`): every split, fold-in and draw of the
process then fuses with its neighbours and compiles faster, with the same bits.

On CPU, jax lowers the Threefry-2x32 hash as a rolled `fori_loop` of five iterations
(to keep compilation small). Inside a training step that loop is a `while` op XLA
cannot fuse or vectorise, so 1,024 replay indices cost ~50 us and an update's
2 x 5,120 Gumbel draws ~200 us, more than the networks. `fast_key` rewraps a
Threefry key into a PRNG implementation whose `random_bits` is the same hash written
unrolled in plain `lax` ops (jax's own non-CPU lowering), which XLA fuses with the
consumer. Split, fold-in and seeding are jax's Threefry functions, and the bits are
identical to `jax.random.bits` of the same key (partitionable counters, jax's
default; tests/test_rng.py checks it), so `jax.random.randint(fast_key(k), ...)`,
`uniform`, `gumbel`, ... return exactly what they return for `k`: results do not
change, only the speed.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from jax.extend import random as jex_random
from jax.extend.core.primitives import threefry2x32_p
from jax.interpreters import mlir

_THREEFRY = jex_random.threefry_prng_impl
_ROTATIONS = ((13, 15, 26, 6), (17, 29, 16, 24))


def _rotl(x: jax.Array, r: int) -> jax.Array:
    return lax.shift_left(x, np.uint32(r)) | lax.shift_right_logical(x, np.uint32(32 - r))


def threefry2x32(k1: jax.Array, k2: jax.Array, x1: jax.Array, x2: jax.Array):
    """The Threefry-2x32 hash (20 rounds) of counter words (x1, x2) under key (k1, k2)."""
    ks = (k1, k2, k1 ^ k2 ^ np.uint32(0x1BD11BDA))
    x = [x1 + ks[0], x2 + ks[1]]
    for i in range(5):
        for r in _ROTATIONS[i % 2]:
            x[0] = x[0] + x[1]
            x[1] = _rotl(x[1], r) ^ x[0]
        x[0] = x[0] + ks[(i + 1) % 3]
        x[1] = x[1] + ks[(i + 2) % 3] + np.uint32(i + 1)
    return x[0], x[1]


def _random_bits(key: jax.Array, bit_width: int, shape: tuple[int, ...]) -> jax.Array:
    n = math.prod(shape)
    if not jax.config.jax_threefry_partitionable or n >= 2**32:
        # jax's other counter layouts: defer to jax (same bits, its own speed).
        return _THREEFRY.random_bits(key, bit_width, shape)
    # Partitionable layout: the counter of element i (row-major) is the 64-bit i, as
    # (high word, low word) = (0, i) below 2**32 elements.
    lo = lax.iota(np.uint32, n).reshape(shape) if shape else jnp.uint32(0)
    hi = jnp.zeros_like(lo)
    b1, b2 = threefry2x32(key[0], key[1], hi, lo)
    if bit_width == 64:
        return (b1.astype(np.uint64) << np.uint64(32)) | b2.astype(np.uint64)
    bits = b1 ^ b2
    return bits if bit_width == 32 else bits.astype(np.dtype(f"uint{bit_width}"))


FAST_THREEFRY = jex_random.define_prng_impl(
    key_shape=(2,),
    seed=_THREEFRY.seed,
    split=_THREEFRY.split,
    random_bits=_random_bits,
    fold_in=_THREEFRY.fold_in,
    name="threefry2x32_unrolled",
    tag="fry_u",
)


def fast_key(key: jax.Array) -> jax.Array:
    """`key` (a raw uint32[2] Threefry key) as a typed key drawing the same bits faster."""
    return jax.random.wrap_key_data(jax.random.key_data(key), impl=FAST_THREEFRY)


def _threefry2x32_rule(k1, k2, x1, x2):
    return list(threefry2x32(k1, k2, x1, x2))


_UNROLLED_RULE = mlir.lower_fun(_threefry2x32_rule, multiple_results=True)


def unroll_threefry_on_cpu() -> None:
    """Lower jax's Threefry primitive on CPU as the unrolled hash above (idempotent).

    jax's CPU rule is the same hash as a rolled 5-iteration loop, a `while` op in
    every program that splits, folds in or draws a key: XLA compiles each such loop
    on its own and cannot fuse across it. The unrolled rule (what jax itself lowers
    on platforms other than CPU) computes the same 32-bit words (tests/test_rng.py
    checks them against the reference hash), so `jax.random` draws exactly what it
    drew before, in every module of the process. Programs with many key operations
    compile faster (an evaluation: about half the time), the largest ones a little
    slower (a training chunk: +10 %). Applies to programs traced after it runs (this
    module runs it on import, before any of the package's programs)."""
    mlir.register_lowering(threefry2x32_p, _UNROLLED_RULE, platform="cpu")


unroll_threefry_on_cpu()
