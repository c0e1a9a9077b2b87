"""The one data vocabulary: a batch (or buffer) of transitions, used everywhere."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

SOURCE_SELF = 0
"""Source flag of an experience the agent collected itself."""
SOURCE_DEMO = 1
"""Source flag of a demonstration (human or scripted)."""

FIELD_DTYPES = {
    "obs": np.float32,
    "action": np.float32,
    "reward": np.float32,
    "next_obs": np.float32,
    "terminated": np.bool_,
    "truncated": np.bool_,
    "source": np.int8,
}


class Transition(NamedTuple):
    """Transitions with a leading batch axis (NumPy or JAX arrays; a pytree)."""

    obs: np.ndarray  # (N, obs_dim) float32
    action: np.ndarray  # (N, 5) float32
    reward: np.ndarray  # (N,) float32
    next_obs: np.ndarray  # (N, obs_dim) float32
    terminated: np.ndarray  # (N,) bool: reached the goal; no bootstrap
    truncated: np.ndarray  # (N,) bool: time limit; bootstrap as usual
    source: np.ndarray  # (N,) int8: SOURCE_SELF or SOURCE_DEMO

    @property
    def size(self) -> int:
        """The number of transitions (the leading axis; `len()` is the field count)."""
        return int(self.reward.shape[0])

    @staticmethod
    def concatenate(parts: list[Transition]) -> Transition:
        """Join batches along the leading axis."""
        return Transition(*(np.concatenate(f) for f in zip(*parts, strict=True)))

    def take(self, index: np.ndarray) -> Transition:
        """The transitions at `index` (any NumPy index)."""
        return Transition(*(np.asarray(f)[index] for f in self))

    def to_numpy(self) -> Transition:
        """Host NumPy copy with the canonical dtypes."""
        return Transition(
            *(np.asarray(v, dtype=FIELD_DTYPES[k]) for k, v in zip(self._fields, self, strict=True))
        )

