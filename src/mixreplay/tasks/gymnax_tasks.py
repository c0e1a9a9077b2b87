"""gymnax's continuous-control tasks as JAX-native tasks: MountainCarContinuous, Pendulum.

gymnax (https://github.com/RobertTLange/gymnax) writes the classic-control environments
in JAX with the `Environment` API (`reset_env(key, params)`, `step_env(key, state,
action, params)`). These tasks call `step_env`, not `step`, because the study's loop
resets episodes itself (gymnax's `step` resets automatically). gymnax's `done` is its
terminal condition; the time limit becomes `truncated` here, so a truncated step
bootstraps as it should.

Success: MountainCarContinuous, reaching the flag (its only termination);
Pendulum has no terminal state: an episode whose return is at least -200 counts as a
success (a swing-up that holds the pendulum upright; a random policy scores about
-1,200).
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any, ClassVar

import gymnax  # the gymnax extra: `tasks.registry` names it when missing
import jax
import jax.numpy as jnp
import numpy as np

from mixreplay.tasks.jax_task import JaxTask, StepOut
from mixreplay.tasks.spec import ActionSpec, SuccessRule, TaskSpec


@functools.cache
def _gymnax_env(name: str) -> tuple[Any, Any]:
    return gymnax.make(name)


@functools.cache
def _spec(name: str, success: SuccessRule) -> TaskSpec:
    env, params = _gymnax_env(name)
    box = env.action_space(params)
    low = np.broadcast_to(np.asarray(box.low, np.float32), box.shape)
    high = np.broadcast_to(np.asarray(box.high, np.float32), box.shape)
    obs_dim = int(np.prod(env.observation_space(params).shape))
    action = ActionSpec("box", int(box.shape[0]), tuple(low.tolist()), tuple(high.tolist()))
    return TaskSpec(f"gymnax/{name}", "jax", obs_dim, action, int(params.max_steps_in_episode),
                    success)


@dataclasses.dataclass(frozen=True)
class GymnaxTask(JaxTask):
    """A gymnax environment with its default parameters, by name."""

    name: str
    """gymnax's id, e.g. 'MountainCarContinuous-v0'."""
    success: SuccessRule
    """How an episode's success is decided (`--success` overrides the task's own)."""

    def _env(self) -> tuple[Any, Any]:
        return _gymnax_env(self.name)

    @property
    def spec(self) -> TaskSpec:
        return _spec(self.name, self.success)

    def reset(self, key: jax.Array) -> tuple[jax.Array, Any]:
        env, params = self._env()
        obs, state = env.reset_env(key, params)
        return jnp.asarray(obs, jnp.float32).reshape(-1), state

    def reset_to_seed(self, seed: jax.Array) -> tuple[jax.Array, Any]:
        return self.reset(jax.random.PRNGKey(seed))

    def step(self, key: jax.Array, state: Any, action: jax.Array) -> StepOut:
        env, params = self._env()
        obs, state, reward, done, _ = env.step_env(key, state, self._action(action), params)
        terminated = jnp.asarray(done, jnp.bool_)
        truncated = (state.time >= params.max_steps_in_episode) & ~terminated
        return StepOut(jnp.asarray(obs, jnp.float32).reshape(-1), state,
                       jnp.asarray(reward, jnp.float32).reshape(()), terminated, truncated,
                       terminated)

    def _action(self, action: jax.Array) -> jax.Array:
        return action

    def trace(self, state: Any) -> jax.Array:
        env, params = self._env()
        return jnp.asarray(env.get_obs(state), jnp.float32).reshape(-1)


@dataclasses.dataclass(frozen=True)
class MountainCarContinuousTask(GymnaxTask):
    """gymnax's MountainCarContinuous-v0 (999 steps; success: reaching the flag)."""

    name: str = "MountainCarContinuous-v0"
    success: SuccessRule = SuccessRule("terminated")
    gymnasium_id: ClassVar[str] = "MountainCarContinuous-v0"
    """Gymnasium's twin (the same dynamics): its Minari datasets and demonstrators serve
    this task."""


@dataclasses.dataclass(frozen=True)
class PendulumTask(GymnaxTask):
    """gymnax's Pendulum-v1 (200 steps; success: a return of at least -200)."""

    name: str = "Pendulum-v1"
    success: SuccessRule = SuccessRule("return-at-least", threshold=-200.0)
    gymnasium_id: ClassVar[str] = "Pendulum-v1"
    """Gymnasium's twin (the same dynamics): its Minari datasets serve this task."""

    def _action(self, action: jax.Array) -> jax.Array:
        # gymnax's Pendulum takes the torque as a scalar-like array of shape (1,).
        return action.reshape(1)
