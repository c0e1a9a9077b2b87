"""`get_task`: a task id to a task, checked before anything runs.

An id of `TASKS` is a JAX-native task (its module is imported when asked for, so an
optional extra is only needed by the tasks that use it); any other id is a registered
Gymnasium id, made a `GymnasiumTask` (the host kind). Every refusal is a `TaskError`
that says what to do: the close ids of an unknown one, the extra to install, how to give
a success rule.
"""

from __future__ import annotations

import dataclasses
import difflib
import functools
import importlib
from typing import Any

import gymnasium as gym

from mixreplay.tasks.gymnasium_task import (
    EXTRA_HINTS,
    GymnasiumTask,
    ensure_registered,
    extra_for,
)
from mixreplay.tasks.spec import SuccessRule, TaskError

TASKS: dict[str, tuple[str, str, str | None]] = {
    "ObstacleNav-v0": ("mixreplay.tasks.obstacle_nav", "ObstacleNavTask", None),
    "mixreplay/ObstacleNav-v0": ("mixreplay.tasks.obstacle_nav", "ObstacleNavTask", None),
    "gymnax/MountainCarContinuous-v0": ("mixreplay.tasks.gymnax_tasks",
                                        "MountainCarContinuousTask", "gymnax"),
    "gymnax/Pendulum-v1": ("mixreplay.tasks.gymnax_tasks", "PendulumTask", "gymnax"),
}
"""The JAX-native tasks, id to (module, class, the extra it needs or None). Adding one
is writing its `JaxTask` subclass and naming it here."""


def _jax_task(task_id: str, success: SuccessRule | None, max_steps: int | None) -> Any:
    module_name, class_name, extra = TASKS[task_id]
    try:
        module = importlib.import_module(module_name)
    except ImportError as e:
        if e.name == module_name:
            raise TaskError(f"task {task_id!r}: its module {module_name} is not part of "
                            "this installation") from None
        hint = f": {EXTRA_HINTS[extra]}" if extra else ""
        raise TaskError(f"task {task_id!r} needs a dependency that is not installed "
                        f"({e}){hint}") from None
    cls = getattr(module, class_name)
    if class_name == "ObstacleNavTask":
        if success is not None:
            raise TaskError(f"task {task_id!r}: its success rule is fixed (reaching the "
                            "goal, which terminates the episode); drop --success")
        if max_steps is None:
            return cls()
        from mixreplay.env.core import EnvParams

        return cls(EnvParams(max_steps=max_steps))
    fields = {f.name for f in dataclasses.fields(cls)}
    kwargs: dict[str, Any] = {}
    for name, value in (("success", success), ("max_steps", max_steps)):
        if value is None:
            continue
        if name not in fields:
            raise TaskError(f"task {task_id!r}: its {name} is fixed; drop "
                            f"--{name.replace('_', '-')}")
        kwargs[name] = value
    return cls(**kwargs)


def close_task_ids(task_id: str, n: int = 5) -> list[str]:
    """The known ids (JAX tasks and Gymnasium's registry) closest to `task_id`."""
    return difflib.get_close_matches(task_id, [*TASKS, *gym.registry], n=n, cutoff=0.6)


@functools.lru_cache(maxsize=64)
def get_task(task_id: str, *, success: str | None = None, max_steps: int | None = None):
    """The task of `task_id`: a JAX task of `TASKS`, else a `GymnasiumTask`.

    `success` is a rule in `SuccessRule.parse`'s form (info:KEY, terminated, return>=R,
    terminated+return>=R), overriding the known one; `max_steps` overrides the episode
    limit. A Gymnasium task's spec is computed here (the environment is made once), so an
    unknown id, a missing extra, a non-Box action space or a missing success rule is
    refused (TaskError) before anything runs. Tasks are immutable, so each (id, success,
    max_steps) is made once per process; a refusal is not kept and is raised again."""
    if max_steps is not None and (isinstance(max_steps, bool) or int(max_steps) != max_steps
                                  or max_steps < 1):
        raise TaskError(f"task {task_id!r}: max_steps must be a positive integer, got "
                        f"{max_steps!r}")
    rule = None
    if success is not None:
        try:
            rule = SuccessRule.parse(success)
        except ValueError as e:
            raise TaskError(f"task {task_id!r}: --success: {e}") from None
    if task_id in TASKS:
        return _jax_task(task_id, rule, max_steps)
    ensure_registered(task_id)
    if task_id not in gym.registry:
        close = close_task_ids(task_id)
        hint = f"; close: {', '.join(close)}" if close else ""
        extra = extra_for(task_id)
        more = f" (its environments need {EXTRA_HINTS[extra]})" if extra else ""
        raise TaskError(f"unknown task {task_id!r}: not a JAX task ({', '.join(TASKS)}) nor "
                        f"a registered Gymnasium id{more}{hint}")
    task = GymnasiumTask(task_id, success=rule, max_steps=max_steps)
    task.spec  # noqa: B018 (refuses here: missing extra, non-Box actions, no success rule)
    return task
