"""Actor and critic MLPs (openai/maddpg's `mlp_model`: 2 hidden ReLU layers of 64 units).

The dense layers are flax `nn.Dense` with one change: their matrix product has a
hand-written backward pass. XLA:CPU runs a layer's weight gradient x^T @ dy (a
(batch, k)^T @ (batch, m) product, contracting over the batch) at a third of its
forward rate, and the narrow ones (m = 5 actions, m = 1 Q value) at a tenth;
splitting the batch into 8 slices, one batched product and a sum of the 8 partial
gradients, runs 1.4x to 7x faster (benchmarks/update_profile.py). The result is the
same gradient up to float32 rounding (the sum is taken in a different order).

The ReLU has a hand-written backward pass too: the same gradient bit for bit, computed
in a form XLA:CPU runs faster (see `relu`).
"""

from __future__ import annotations

from collections.abc import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp

_SPLITS = 8  # batch slices of a weight gradient


def _weight_grad(x: jax.Array, dy: jax.Array) -> jax.Array:
    """x^T @ dy for x (n, k), dy (n, m): per batch slice, then summed."""
    n = x.shape[0]
    if n % _SPLITS or n < 8 * _SPLITS:
        return x.T @ dy
    xs = x.reshape(_SPLITS, n // _SPLITS, x.shape[1])
    dys = dy.reshape(_SPLITS, n // _SPLITS, dy.shape[1])
    return jnp.sum(jnp.einsum("sbk,sbm->skm", xs, dys), axis=0)


@jax.custom_vjp
def matmul(x: jax.Array, w: jax.Array) -> jax.Array:
    """x @ w for x (n, k) and w (k, m), with the faster weight gradient above."""
    return x @ w


def _matmul_fwd(x, w):
    return x @ w, (x, w)


def _matmul_bwd(res, dy):
    x, w = res
    return dy @ w.T, _weight_grad(x, dy)


matmul.defvjp(_matmul_fwd, _matmul_bwd)


def _dense_dot(lhs, rhs, dimension_numbers, precision=None, preferred_element_type=None):
    # nn.Dense contracts the last axis of the input with the kernel's first.
    (lc, rc), (lb, rb) = dimension_numbers
    if tuple(lc) != (lhs.ndim - 1,) or tuple(rc) != (0,) or lb or rb or rhs.ndim != 2:
        return jax.lax.dot_general(lhs, rhs, dimension_numbers, precision,
                                   preferred_element_type)
    out = matmul(lhs.reshape(-1, lhs.shape[-1]), rhs)
    return out.reshape(lhs.shape[:-1] + (rhs.shape[1],))


@jax.custom_vjp
def relu(x: jax.Array) -> jax.Array:
    """max(x, 0), whose gradient is g * sign(max(x, 0)).

    sign of the output is exactly 1 where x > 0 and 0 elsewhere, so this is jax's ReLU
    gradient (select(x > 0, g, 0)) value for value, except that a non-finite g at
    x <= 0 gives NaN instead of 0. XLA:CPU runs jax's form as a loop that recomputes the
    pre-activation and selects; a multiply by the output's sign is ~5 % of the whole
    update faster (benchmarks/update_profile.py), with the same trained parameters bit
    for bit (tests/agent/test_networks.py).
    """
    return jnp.maximum(x, 0)


def _relu_fwd(x):
    y = jnp.maximum(x, 0)
    return y, y


def _relu_bwd(y, g):
    return (g * jnp.sign(y),)


relu.defvjp(_relu_fwd, _relu_bwd)


# tf.contrib.layers.fully_connected, which openai/maddpg uses, initialises with Glorot uniform.
_KERNEL_INIT = nn.initializers.glorot_uniform()


class MLP(nn.Module):
    """Dense ReLU layers of `hidden` widths, then a linear output of `out_dim`."""

    hidden: Sequence[int]
    out_dim: int
    layer_norm: bool = False

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        for width in self.hidden:
            x = nn.Dense(width, kernel_init=_KERNEL_INIT, dot_general=_dense_dot)(x)
            if self.layer_norm:
                x = nn.LayerNorm()(x)
            x = relu(x)
        return nn.Dense(self.out_dim, kernel_init=_KERNEL_INIT, dot_general=_dense_dot)(x)


class Actor(nn.Module):
    """Policy network: observation -> logits over the 5 action components."""

    hidden: Sequence[int]
    action_dim: int = 5

    @nn.compact
    def __call__(self, obs: jax.Array) -> jax.Array:
        return MLP(self.hidden, self.action_dim)(obs)


class Critic(nn.Module):
    """Q network: (observation, action) -> Q value, shape (...,)."""

    hidden: Sequence[int]
    layer_norm: bool = False

    @nn.compact
    def __call__(self, obs: jax.Array, action: jax.Array) -> jax.Array:
        x = jnp.concatenate([obs, action], axis=-1)
        return MLP(self.hidden, 1, self.layer_norm)(x)[..., 0]
