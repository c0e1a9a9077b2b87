"""What the study needs to know of a task: its spaces, episode limit and success rule.

A `TaskSpec` is plain, hashable data (it is a static argument of jitted functions and
goes into run folders as JSON). The two kinds of task that carry one are in
`tasks.jax_task` (the environment is JAX: reset and step run inside the jitted
training run) and `tasks.gymnasium_task` (any registered Gymnasium id: the
environment steps in Python, the learner's updates stay jitted).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Literal

from mixreplay.errors import MixreplayError


class TaskError(MixreplayError, ValueError):
    """A task id, success rule or episode limit the study refuses; the message says why
    and what to do (a close id, the extra to install, how to give a rule)."""


ActionKind = Literal["keys", "box"]
ACTION_KINDS = ("keys", "box")
SuccessKind = Literal["info", "terminated", "return-at-least", "terminated-return-at-least"]
SUCCESS_KINDS = ("info", "terminated", "return-at-least", "terminated-return-at-least")


@dataclasses.dataclass(frozen=True)
class ActionSpec:
    """The action space as the learner sees it."""

    kind: ActionKind
    """'keys': ObstacleNav's 5-vector of key weights in [0, 1] (no-op, left, right, down,
    up), acted by openai/maddpg's Gumbel-softmax actor; 'box': a continuous
    `gymnasium.spaces.Box`, acted by a tanh-squashed deterministic actor (DDPG/TD3)."""
    dim: int
    """Width of the action vector."""
    low: tuple[float, ...]
    """Lower bound of every component (finite)."""
    high: tuple[float, ...]
    """Upper bound of every component (finite, above `low`)."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "low", tuple(float(x) for x in self.low))
        object.__setattr__(self, "high", tuple(float(x) for x in self.high))
        if self.kind not in ACTION_KINDS:
            raise ValueError(f"ActionSpec.kind: {self.kind!r}, allowed: {', '.join(ACTION_KINDS)}")
        if self.dim < 1 or len(self.low) != self.dim or len(self.high) != self.dim:
            raise ValueError(f"ActionSpec: dim {self.dim} with {len(self.low)} lower and "
                             f"{len(self.high)} upper bounds")
        for lo, hi in zip(self.low, self.high, strict=True):
            if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
                raise ValueError(f"ActionSpec: bounds must be finite with low < high, got "
                                 f"[{lo}, {hi}]")

    def to_dict(self) -> dict[str, Any]:
        """Plain-Python view (JSON)."""
        return {"kind": self.kind, "dim": self.dim, "low": list(self.low),
                "high": list(self.high)}


KEYS_ACTION = ActionSpec("keys", 5, (0.0,) * 5, (1.0,) * 5)
"""ObstacleNav's action: five key weights in [0, 1]."""


@dataclasses.dataclass(frozen=True)
class SuccessRule:
    """How an episode's success is decided."""

    kind: SuccessKind = "info"
    """'info': `info[key]` is true at some step (Gymnasium-Robotics' 'success',
    'is_success'); 'terminated': the episode terminated (not truncated); 'return-at-least':
    the episode's return is at least `threshold`; 'terminated-return-at-least': both."""
    key: str = "success"
    """The info key of kind 'info'."""
    threshold: float = 0.0
    """The return of kinds 'return-at-least' and 'terminated-return-at-least'."""

    def __post_init__(self) -> None:
        if self.kind not in SUCCESS_KINDS:
            raise ValueError(f"SuccessRule.kind: {self.kind!r}, allowed: "
                             f"{', '.join(SUCCESS_KINDS)}")
        if not math.isfinite(self.threshold):
            raise ValueError(f"SuccessRule.threshold: must be finite, got {self.threshold}")

    def decide(self, terminated: bool, episode_return: float, info_success: bool) -> bool:
        """The episode's success from how it ended, its return and whether the info key
        was ever true."""
        if self.kind == "info":
            return bool(info_success)
        if self.kind == "terminated":
            return bool(terminated)
        if self.kind == "return-at-least":
            return episode_return >= self.threshold
        return bool(terminated) and episode_return >= self.threshold

    def decide_episode(self, step_success: Any, terminated: Any, episode_return: Any) -> Any:
        """`decide` on arrays (JAX or NumPy, traced or not): whether the task's own success
        flag was true at a step, whether the episode terminated, and its return."""
        if self.kind == "info":
            return step_success
        if self.kind == "terminated":
            return terminated
        if self.kind == "return-at-least":
            return episode_return >= self.threshold
        return terminated & (episode_return >= self.threshold)

    def describe(self) -> str:
        """One line for reports: what counts as a success."""
        return {"info": f"info[{self.key!r}] is true",
                "terminated": "the episode terminates before the time limit",
                "return-at-least": f"the episode's return is at least {self.threshold:g}",
                "terminated-return-at-least":
                    f"the episode terminates with a return of at least {self.threshold:g}",
                }[self.kind]

    def to_dict(self) -> dict[str, Any]:
        """Plain-Python view (JSON)."""
        return dataclasses.asdict(self)

    @staticmethod
    def parse(text: str) -> SuccessRule:
        """`info:KEY`, `terminated`, `return>=R` or `terminated+return>=R` (the CLI's form)."""
        text = text.strip()
        if text.startswith("info:") and len(text) > 5:
            return SuccessRule("info", key=text[5:])
        if text == "terminated":
            return SuccessRule("terminated")
        for prefix, kind in (("terminated+return>=", "terminated-return-at-least"),
                             ("return>=", "return-at-least")):
            if text.startswith(prefix):
                try:
                    return SuccessRule(kind, threshold=float(text[len(prefix):]))
                except ValueError:
                    break
        raise ValueError(f"success rule {text!r}: allowed forms are info:KEY, terminated, "
                         "return>=R, terminated+return>=R")


@dataclasses.dataclass(frozen=True)
class TaskSpec:
    """A task as the study sees it."""

    id: str
    """The task's id (a Gymnasium id, or a JAX-native task's name)."""
    kind: Literal["jax", "host"]
    """'jax': reset and step are JAX functions (jitted, vmappable); 'host': a Gymnasium
    environment stepped in Python."""
    obs_dim: int
    """Width of the (flattened) observation vector."""
    action: ActionSpec
    """The action space."""
    max_steps: int
    """The episode limit (steps after which an episode is truncated)."""
    success: SuccessRule
    """How an episode's success is decided."""

    def to_dict(self) -> dict[str, Any]:
        """Plain-Python view (JSON)."""
        return {"id": self.id, "kind": self.kind, "obs_dim": self.obs_dim,
                "action": self.action.to_dict(), "max_steps": self.max_steps,
                "success": self.success.to_dict()}
