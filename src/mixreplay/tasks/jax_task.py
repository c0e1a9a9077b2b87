"""JAX-native tasks: reset and step are JAX functions, run inside the jitted training run.

A `JaxTask` follows the gymnax `Environment` API in spirit (explicit state, a key per
call, no hidden randomness) with what the study needs on top:

- `reset(key) -> (obs, state)`: a training episode's start, drawn from `key`;
- `reset_to_seed(seed) -> (obs, state)`: an evaluation episode's start, from an int32
  evaluation seed (the same seed gives the same start at every checkpoint);
- `step(key, state, action) -> StepOut`: one step with no automatic reset;
- `trace(state)`: what an evaluation episode records per step for drawing it.

Tasks are frozen dataclasses (hashable), so a task is a static argument of the jitted
functions and two equal tasks share compiled programs. Adding one: subclass `JaxTask`,
give it a `spec` and the four methods, and name it in `tasks.registry.TASKS`.
"""

from __future__ import annotations

import dataclasses
from typing import Any, NamedTuple

import jax

from mixreplay.tasks.spec import TaskSpec


class StepOut(NamedTuple):
    """One step of a JAX task."""

    obs: jax.Array  # (obs_dim,) float32, the observation after the step
    state: Any  # the task's state after the step
    reward: jax.Array  # () float32
    terminated: jax.Array  # () bool: the episode ended (no bootstrap)
    truncated: jax.Array  # () bool: the episode limit (bootstrap as usual)
    success: jax.Array  # () bool: this step decides a success (by the task's rule)


@dataclasses.dataclass(frozen=True)
class JaxTask:
    """Base of the JAX-native tasks (see the module docstring)."""

    @property
    def spec(self) -> TaskSpec:
        """The task's spaces, episode limit and success rule."""
        raise NotImplementedError

    @property
    def obs_dim(self) -> int:
        """Width of the observation vector."""
        return self.spec.obs_dim

    @property
    def max_steps(self) -> int:
        """The episode limit."""
        return self.spec.max_steps

    def reset(self, key: jax.Array) -> tuple[jax.Array, Any]:
        """A training episode's start drawn from `key`: (obs, state)."""
        raise NotImplementedError

    def reset_to_seed(self, seed: jax.Array) -> tuple[jax.Array, Any]:
        """An evaluation episode's start from an int32 evaluation seed: (obs, state)."""
        raise NotImplementedError

    def step(self, key: jax.Array, state: Any, action: jax.Array) -> StepOut:
        """One step (no automatic reset)."""
        raise NotImplementedError

    def trace(self, state: Any) -> jax.Array:
        """What an evaluation episode records of each step's state (for drawing it)."""
        raise NotImplementedError
