"""Actor and critic MLPs (openai/maddpg's `mlp_model`: 2 hidden ReLU layers of 64 units)."""

from __future__ import annotations

from collections.abc import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp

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
            x = nn.Dense(width, kernel_init=_KERNEL_INIT)(x)
            if self.layer_norm:
                x = nn.LayerNorm()(x)
            x = nn.relu(x)
        return nn.Dense(self.out_dim, kernel_init=_KERNEL_INIT)(x)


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
