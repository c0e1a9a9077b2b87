"""ObstacleNav, the paper's task, as a JAX-native task (`mixreplay.env.core`'s physics).

Success is reaching the goal, which is also what terminates an episode; the evaluation
seeds are layout seeds (`study.evaluate.eval_layout_seeds`), and an evaluation episode
records the agent's position per step.
"""

from __future__ import annotations

import dataclasses
from typing import Any, ClassVar

import jax

from mixreplay.env import core
from mixreplay.env.core import EnvParams
from mixreplay.tasks.jax_task import JaxTask, StepOut
from mixreplay.tasks.spec import KEYS_ACTION, SuccessRule, TaskSpec

TASK_ID = "ObstacleNav-v0"
"""The task's name in `mixreplay study --env` (its Gymnasium id is
`mixreplay/ObstacleNav-v0`)."""


@dataclasses.dataclass(frozen=True)
class ObstacleNavTask(JaxTask):
    """ObstacleNav with the given physics (`EnvParams`)."""

    params: EnvParams = dataclasses.field(default_factory=EnvParams)
    """The environment's numbers (the specification's defaults)."""

    gymnasium_id: ClassVar[str] = "mixreplay/ObstacleNav-v0"
    """The Gymnasium id of the same environment (Minari datasets recorded on it serve
    this task)."""

    @property
    def spec(self) -> TaskSpec:
        return TaskSpec(TASK_ID, "jax", self.params.obs_dim, KEYS_ACTION,
                        self.params.max_steps, SuccessRule("terminated"))

    @property
    def obs_dim(self) -> int:
        return self.params.obs_dim

    @property
    def max_steps(self) -> int:
        return self.params.max_steps

    def reset(self, key: jax.Array) -> tuple[jax.Array, Any]:
        return core.reset(key, self.params)

    def reset_to_seed(self, seed: jax.Array) -> tuple[jax.Array, Any]:
        return core.reset_to_seed(seed, self.params)

    def step(self, key: jax.Array, state: Any, action: jax.Array) -> StepOut:
        obs, state, reward, terminated, truncated, _ = core.step(key, state, action,
                                                                 self.params)
        return StepOut(obs, state, reward, terminated, truncated, terminated)

    def trace(self, state: Any) -> jax.Array:
        return state.agent_pos


def as_task(task_or_params: JaxTask | EnvParams) -> JaxTask:
    """A JAX task from a task or from ObstacleNav's `EnvParams` (the older argument)."""
    if isinstance(task_or_params, EnvParams):
        return ObstacleNavTask(task_or_params)
    return task_or_params
