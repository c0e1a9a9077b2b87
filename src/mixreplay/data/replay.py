"""JAX replay buffers (fixed-capacity rings of Transitions) and per-batch sampling.

A `ReplayBuffer` is a pytree: a `Transition` whose fields are arrays of length
`capacity`, the number of valid slots `size`, and the next insert position `pos`.
Every function is pure and jittable; the sampling ratio `p` of
`sample_two_sources` may be a traced value, so ratios can be a `vmap` axis.
"""

from __future__ import annotations

from typing import Literal

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from mixreplay.data.transition import FIELD_DTYPES, SOURCE_DEMO, SOURCE_SELF, Transition
from mixreplay.rng import fast_key

MixMode = Literal["bernoulli", "exact"]
MIX_MODES = ("bernoulli", "exact")


@struct.dataclass
class ReplayBuffer:
    """A ring of transitions: `data` fields have leading length `capacity`."""

    data: Transition
    size: jax.Array  # () int32, number of valid slots
    pos: jax.Array  # () int32, slot the next transition goes to

    @property
    def capacity(self) -> int:
        """Number of slots."""
        return int(self.data.reward.shape[-1])


def _empty(capacity: int, obs_dim: int, action_dim: int) -> Transition:
    shapes = {
        "obs": (capacity, obs_dim),
        "action": (capacity, action_dim),
        "reward": (capacity,),
        "next_obs": (capacity, obs_dim),
        "terminated": (capacity,),
        "truncated": (capacity,),
        "source": (capacity,),
    }
    return Transition(*(jnp.zeros(shapes[k], FIELD_DTYPES[k]) for k in Transition._fields))


def buffer_init(capacity: int, obs_dim: int, action_dim: int = 5) -> ReplayBuffer:
    """An empty buffer of `capacity` slots for observations of width `obs_dim` and actions
    of width `action_dim` (5: ObstacleNav's keys)."""
    if capacity < 1:
        raise ValueError(f"buffer capacity must be at least 1, got {capacity}")
    return ReplayBuffer(_empty(capacity, obs_dim, action_dim), jnp.int32(0), jnp.int32(0))


def _as_jax(tr: Transition) -> Transition:
    return Transition(
        *(jnp.asarray(v, FIELD_DTYPES[k]) for k, v in zip(Transition._fields, tr, strict=True))
    )


def buffer_from_transitions(tr: Transition, capacity: int | None = None) -> ReplayBuffer:
    """A buffer holding `tr` in order (capacity defaults to tr.size; must be >= tr.size)."""
    n = int(np.shape(tr.reward)[0])
    capacity = n if capacity is None else int(capacity)
    if n < 1:
        raise ValueError("cannot build a replay buffer from zero transitions")
    if capacity < n:
        raise ValueError(f"buffer capacity {capacity} is smaller than the {n} transitions given")
    data = _as_jax(tr)
    if capacity > n:
        pad = _empty(capacity - n, int(np.shape(tr.obs)[1]), int(np.shape(tr.action)[1]))
        data = Transition(*(jnp.concatenate([a, b]) for a, b in zip(data, pad, strict=True)))
    return ReplayBuffer(data, jnp.int32(n), jnp.int32(n % capacity))


def buffer_add(buf: ReplayBuffer, tr: Transition, mask: jax.Array | None = None) -> ReplayBuffer:
    """Append the transitions `tr` (leading batch axis) in order, overwriting the oldest.

    With `mask` (bool, per transition) only the masked ones are appended, in order, with
    no gaps. If more than `capacity` arrive at once, only the last `capacity` are kept.
    """
    cap = buf.capacity
    n = tr.reward.shape[0]
    keep = jnp.ones((n,), bool) if mask is None else mask.astype(bool)
    count = jnp.sum(keep, dtype=jnp.int32)
    rank = jnp.cumsum(keep, dtype=jnp.int32) - 1  # order among the kept ones
    # Of an over-long batch only the newest `cap` survive; others are dropped.
    survives = keep & (rank >= count - cap)
    slot = jnp.where(survives, (buf.pos + rank) % cap, cap)  # cap = out of range -> dropped
    data = jax.tree.map(
        lambda store, new: store.at[slot].set(new.astype(store.dtype), mode="drop"),
        buf.data,
        _as_jax(tr),
    )
    return ReplayBuffer(
        data=data,
        size=jnp.minimum(buf.size + count, cap).astype(jnp.int32),
        pos=((buf.pos + count) % cap).astype(jnp.int32),
    )


def buffer_sample(key: jax.Array, buf: ReplayBuffer, batch_size: int) -> Transition:
    """`batch_size` transitions drawn uniformly with replacement from the valid slots.

    The indices are `jax.random.randint(key, ...)` bit for bit, drawn through `fast_key`.
    """
    idx = jax.random.randint(fast_key(key), (batch_size,), 0, jnp.maximum(buf.size, 1))
    return jax.tree.map(lambda a: a[idx], buf.data)


def sample_two_sources(
    key: jax.Array,
    self_buf: ReplayBuffer,
    demo_buf: ReplayBuffer,
    p: jax.Array | float,
    batch_size: int,
    mode: MixMode = "bernoulli",
) -> Transition:
    """A batch mixing two buffers: demonstrations with ratio `p`, self-exploration otherwise.

    mode 'bernoulli': each sample comes from `demo_buf` with probability p;
    'exact': the first round(p * batch_size) samples come from `demo_buf`, the rest
    from `self_buf`. p = 0 and p = 1 are exact in both modes. The `source` field of
    the result is set from the buffer each sample came from (SOURCE_DEMO / SOURCE_SELF),
    so the realised demonstration fraction is `mean(batch.source == SOURCE_DEMO)`.
    """
    if mode not in MIX_MODES:
        raise ValueError(f"mix mode {mode!r} is not one of {list(MIX_MODES)}")
    key_choice, key_self, key_demo = jax.random.split(key, 3)
    p = jnp.asarray(p, jnp.float32)
    if mode == "bernoulli":
        # u < p with u in [0, 1): never for p = 0, always for p = 1.
        from_demo = jax.random.uniform(fast_key(key_choice), (batch_size,)) < p
    else:
        n_demo = jnp.round(p * batch_size).astype(jnp.int32)
        from_demo = jnp.arange(batch_size) < n_demo
    own = buffer_sample(key_self, self_buf, batch_size)
    demo = buffer_sample(key_demo, demo_buf, batch_size)

    def pick(a, b):
        cond = from_demo.reshape((batch_size,) + (1,) * (a.ndim - 1))
        return jnp.where(cond, b, a)

    batch = jax.tree.map(pick, own, demo)
    source = jnp.where(from_demo, SOURCE_DEMO, SOURCE_SELF).astype(FIELD_DTYPES["source"])
    return batch._replace(source=source)


def buffer_to_transitions(buf: ReplayBuffer) -> Transition:
    """Host NumPy copy of the valid slots, oldest first."""
    size, pos, cap = int(buf.size), int(buf.pos), buf.capacity
    order = np.arange(size) if size < cap else (np.arange(cap) + pos) % cap
    return Transition(*(np.asarray(a)[order] for a in buf.data)).to_numpy()
