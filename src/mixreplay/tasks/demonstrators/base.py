"""What every task demonstrator is: a policy with `reset(seed)` and `__call__(obs)`.

A demonstrator acts on the observation the Gymnasium environment returns (a `Dict`
observation may also be given flattened with `gymnasium.spaces.flatten`), returns a
`np.float32` action inside the environment's `Box`, and is deterministic given the seed
of its last `reset`: the only randomness is the optional Gaussian action noise, drawn
from a generator seeded there.
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np


class TaskDemonstrator:
    """Base of the task demonstrators: the action box, the noise and the seeding.

    Subclasses implement `act(obs) -> np.ndarray` (the noiseless action) and may extend
    `reset(seed)` to clear their own state.
    """

    name = ""
    """The demonstrator's registry name."""

    def __init__(self, env: gym.Env, *, noise: float = 0.0) -> None:
        space = env.action_space
        if not isinstance(space, gym.spaces.Box):
            raise ValueError(f"{type(self).__name__}: needs a Box action space, got {space}")
        if not (math.isfinite(noise) and noise >= 0.0):
            raise ValueError(f"noise: must be a finite number >= 0, got {noise}")
        self.env = env
        self.noise = float(noise)
        self.low = space.low.astype(np.float32)
        self.high = space.high.astype(np.float32)
        self._rng = np.random.default_rng(0)

    def settings(self) -> dict[str, Any]:
        """The demonstrator's settings (JSON), written into the dataset's metadata."""
        from mixreplay.tasks.demonstrators import settings

        return settings(self.name, self.noise)

    def reset(self, seed: int) -> None:
        """Start an episode: reseed the action noise and clear any internal state."""
        self._rng = np.random.default_rng(seed)

    def act(self, obs: Any) -> np.ndarray:
        """The noiseless action for `obs` (subclasses)."""
        raise NotImplementedError

    def __call__(self, obs: Any) -> np.ndarray:
        action = np.asarray(self.act(obs), dtype=np.float64)
        if self.noise > 0.0:
            action = action + self._rng.normal(0.0, self.noise, size=action.shape)
        return np.clip(action, self.low, self.high).astype(np.float32)
