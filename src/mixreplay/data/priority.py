"""Proportional prioritised replay over both sources, with DDPGfD's demonstration bonus.

One buffer holds every demonstration and every self-exploration transition (the union
of the two sources, `union_transitions`; `source` marks which is which). Slot i is
drawn with probability P(i) = q_i / sum_j q_j, where q_i = pr_i^alpha is stored per
slot (the `PriorityState`). Every slot starts at q = 1 (uniform over the union). After
each learner update the sampled slots get pr_i = |TD error_i| + eps, plus eps_demo for
demonstrations (Vecerik et al. 2017, DDPGfD), so the share of demonstrations in a batch
is decided by the learner's own errors, not by a fixed p. With twin critics |TD error_i|
is the larger of the two critics' errors against their shared target (`agent.ddpg.update`).

Importance weights correct the bias of the non-uniform draw (Schaul et al. 2016):
w_i = (N * P(i))^-beta, divided by the largest w of the batch, so they lie in (0, 1];
the critic's squared TD errors are weighted by them (`agent.ddpg.update`'s `weights`).

The draw is inverse-CDF sampling in two levels, a sum-tree of depth two: the slots are
stored in rows of BLOCK (the last row padded with q = 0, never drawn); a sample picks
a row by a binary search over the prefix sums of the row totals, then a slot by the
prefix sums inside its row. Rebuilt from q before every draw (a sum over N and a
prefix sum over N / BLOCK row totals), it needs no incremental tree updates, and on
one CPU core it costs a fraction of one prefix sum over all N slots, which XLA's CPU
backend runs slowly, or of a binary tree's ~18 dependent gathers per sample
(benchmarks/mixing_update.py measures the update against the uniform buffer and
flashbax's sum-tree). A slot drawn twice in one batch keeps the larger of its two new
priorities (a deterministic rule: a scatter's order among duplicates is not
specified).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from mixreplay.data.transition import SOURCE_DEMO, SOURCE_SELF, Transition
from mixreplay.rng import fast_key


@dataclass(frozen=True)
class PriorityConfig:
    """Proportional prioritised replay (DDPGfD): priority = |TD| + eps (+ eps_demo)."""

    alpha: float = 0.6
    """Priority exponent, in [0, 1]: P(i) is proportional to priority^alpha (0 = uniform)."""
    beta: float = 0.4
    """Importance-weight exponent, in [0, 1]: w = (N P(i))^-beta, max-normalised per batch
    (0 = no correction, 1 = full)."""
    eps: float = 1e-3
    """Added to every |TD error| (> 0), so no transition's priority falls to 0."""
    eps_demo: float = 0.1
    """DDPGfD's demonstration bonus eps_D (>= 0): added to the priority of demonstrations."""

    def check(self, *, where: str = "priority.") -> None:
        """Raise ValueError naming the first invalid field and its allowed values."""
        checks = {"alpha": (0.0 <= self.alpha <= 1.0, "in [0, 1]"),
                  "beta": (0.0 <= self.beta <= 1.0, "in [0, 1]"),
                  "eps": (self.eps > 0, "greater than 0"),
                  "eps_demo": (self.eps_demo >= 0, "0 or more")}
        for name, (ok, allowed) in checks.items():
            if not ok:
                raise ValueError(f"{where}{name}: {getattr(self, name)!r} is not allowed "
                                 f"(must be {allowed})")

    def to_dict(self) -> dict[str, Any]:
        """Plain-Python view (the TOML table)."""
        return dataclasses.asdict(self)


BLOCK = 32
"""Slots per row of the two-level draw (`priority_sample`)."""


@struct.dataclass
class PriorityState:
    """The stored q = priority^alpha of every slot of the union buffer."""

    q: jax.Array  # (N rounded up to a multiple of BLOCK,) float32; padding q = 0


def priority_init(size: int) -> PriorityState:
    """Every slot at q = 1: the first batch is uniform over the union."""
    if size < 1:
        raise ValueError(f"prioritised replay needs at least 1 slot, got {size}")
    rows = -(-size // BLOCK)
    return PriorityState(jnp.zeros((rows * BLOCK,), jnp.float32).at[:size].set(1.0))


def priority_sample(key: jax.Array, state: PriorityState, batch_size: int, beta: float
                    ) -> tuple[jax.Array, jax.Array]:
    """(indices (B,) int32, importance weights (B,) float32) of one proportional draw.

    Index i is drawn with probability q_i / sum(q) (up to float32 rounding), independently
    per sample, from one uniform draw each (`jax.random.uniform(fast_key(key), (B,))`):
    the row whose prefix sum of row totals first exceeds u, then the slot of that row
    whose prefix sum first exceeds the rest of u. A slot with q = 0 is never drawn.
    The weights' N cancels in the max-normalisation: w_i = (P(i) / min_batch P)^-beta.
    """
    rows = state.q.reshape(-1, BLOCK)
    row_total = rows.sum(axis=1)
    row_cdf = jnp.cumsum(row_total)
    total = row_cdf[-1]
    u = jax.random.uniform(fast_key(key), (batch_size,)) * total
    # The first row whose prefix sum exceeds u (a row of positive total).
    r = jnp.minimum(jnp.searchsorted(row_cdf, u, side="right"), rows.shape[0] - 1)
    picked = rows[r]  # (B, BLOCK)
    rest = jnp.maximum(u - (row_cdf[r] - row_total[r]), 0.0)
    within = jnp.cumsum(picked, axis=1)
    # The first slot whose prefix sum exceeds the rest; past the row's end (rounding),
    # its last slot of positive q.
    count = jnp.sum(within <= rest[:, None], axis=1)
    last = jnp.max(jnp.where(picked > 0, jnp.arange(BLOCK), 0), axis=1)
    idx = (r * BLOCK + jnp.minimum(count, last)).astype(jnp.int32)
    prob = state.q[idx] / total
    w = jnp.power(prob / jnp.min(prob), -jnp.float32(beta))
    return idx, w


def priority_update(state: PriorityState, idx: jax.Array, td_abs: jax.Array,
                    is_demo: jax.Array, cfg: PriorityConfig) -> PriorityState:
    """The sampled slots' new q = (|TD| + eps + eps_demo * is_demo)^alpha (a slot drawn
    twice takes the larger)."""
    pr = td_abs.astype(jnp.float32) + cfg.eps + cfg.eps_demo * is_demo.astype(jnp.float32)
    new = jnp.power(pr, jnp.float32(cfg.alpha))
    q = state.q.at[idx].set(0.0).at[idx].max(new)
    return PriorityState(q)


def union_transitions(demos: Transition, exploration: Transition) -> Transition:
    """Every demonstration, then every self-exploration transition, `source` set to
    SOURCE_DEMO / SOURCE_SELF (NumPy)."""
    demos, exploration = demos.to_numpy(), exploration.to_numpy()
    demos = demos._replace(source=np.full(demos.size, SOURCE_DEMO, demos.source.dtype))
    exploration = exploration._replace(
        source=np.full(exploration.size, SOURCE_SELF, exploration.source.dtype))
    return Transition.concatenate([demos, exploration])
