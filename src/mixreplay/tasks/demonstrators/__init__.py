"""Demonstrators for Gymnasium tasks: task id -> {name: factory}.

A factory takes the environment (made with `gymnasium.make(task_id)`) and a keyword
`noise` (the standard deviation of Gaussian noise added to every action before it is
clipped to the action box; 0 by default) and returns a policy with `reset(seed)` and
`__call__(obs) -> np.float32 action` (`base.TaskDemonstrator`):

- `heuristic` for `LunarLanderContinuous-v3` and `BipedalWalker-v3`: Gymnasium's own
  heuristics (`box2d.py`);
- `waypoint` for the PointMaze mazes: shortest grid path, then PD control (`point_maze.py`);
- `energy` for `MountainCarContinuous-v0`: full force along the velocity (`mountain_car.py`).

Modules import their environment's package only when a demonstrator is built, so this
registry imports with neither Box2D nor MuJoCo installed.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import gymnasium as gym

from mixreplay.tasks.demonstrators.base import TaskDemonstrator
from mixreplay.tasks.gymnasium_task import known_success
from mixreplay.tasks.spec import SuccessRule

Factory = Callable[..., TaskDemonstrator]


def _lunar(env: gym.Env, *, noise: float = 0.0) -> TaskDemonstrator:
    from mixreplay.tasks.demonstrators.box2d import LunarLanderHeuristic

    return LunarLanderHeuristic(env, noise=noise)


def _bipedal(env: gym.Env, *, noise: float = 0.0) -> TaskDemonstrator:
    from mixreplay.tasks.demonstrators.box2d import BipedalWalkerHeuristic

    return BipedalWalkerHeuristic(env, noise=noise)


def _waypoint(env: gym.Env, *, noise: float = 0.0) -> TaskDemonstrator:
    from mixreplay.tasks.demonstrators.point_maze import PointMazeWaypoint

    return PointMazeWaypoint(env, noise=noise)


def _energy(env: gym.Env, *, noise: float = 0.0) -> TaskDemonstrator:
    from mixreplay.tasks.demonstrators.mountain_car import EnergyPumping

    return EnergyPumping(env, noise=noise)


POINT_MAZES = tuple(
    f"PointMaze_{maze}{dense}-v3"
    for maze in ("UMaze", "Open", "Open_Diverse_G", "Open_Diverse_GR", "Medium",
                 "Medium_Diverse_G", "Medium_Diverse_GR", "Large", "Large_Diverse_G",
                 "Large_Diverse_GR")
    for dense in ("", "Dense")
)
"""The Gymnasium-Robotics PointMaze ids (sparse and dense reward) `waypoint` drives."""

DEMONSTRATORS: dict[str, dict[str, Factory]] = {
    "LunarLanderContinuous-v3": {"heuristic": _lunar},
    "BipedalWalker-v3": {"heuristic": _bipedal},
    "MountainCarContinuous-v0": {"energy": _energy},
    **{task_id: {"waypoint": _waypoint} for task_id in POINT_MAZES},
}
"""Every task's demonstrators by name."""

SUCCESS: dict[str, SuccessRule] = {task_id: known_success(task_id) for task_id in DEMONSTRATORS}
"""How the demonstrators' success is counted on each task: the task's rule in the one
table of success rules, `tasks.gymnasium_task.KNOWN_SUCCESS` (landed: terminated with a
return of at least 200; walked to the end: return at least 300, Gymnasium's 'solved';
reached the flag: terminated; reached the goal: info['success'])."""

EXTRAS: dict[str, str] = {
    "LunarLanderContinuous-v3": "box2d",
    "BipedalWalker-v3": "box2d",
    **{task_id: "robotics" for task_id in POINT_MAZES},
}
"""The `mixreplay[...]` extra each task needs (tasks of plain Gymnasium need none)."""


EXTRA_MODULES: dict[str, tuple[str, ...]] = {"box2d": ("Box2D",),
                                             "robotics": ("mujoco", "gymnasium_robotics")}
"""The modules each extra installs (an ImportError of one means the extra is missing)."""


def missing_extra(task_id: str) -> str | None:
    """The extra `task_id` needs and that is not installed (None if none is missing)."""
    import contextlib
    import importlib
    import io

    extra = EXTRAS.get(task_id)
    if extra is None:
        return None
    for module in EXTRA_MODULES[extra]:
        try:
            with contextlib.redirect_stderr(io.StringIO()):
                importlib.import_module(module)
        except ImportError:
            return extra
    return None


def settings(name: str, noise: float) -> dict[str, Any]:
    """A demonstrator's settings as its datasets store them."""
    return {"name": name, "noise": float(noise)}


def demonstrators_for(task_id: str) -> dict[str, Factory]:
    """The demonstrators of `task_id` by name (empty if it has none)."""
    return DEMONSTRATORS.get(task_id, {})


def make(task_id: str, name: str, env: gym.Env, *, noise: float = 0.0) -> TaskDemonstrator:
    """Build demonstrator `name` of `task_id` on `env`; an unknown pair raises KeyError
    naming the ones the task has."""
    have = demonstrators_for(task_id)
    if name not in have:
        allowed = ", ".join(have) if have else "none"
        raise KeyError(f"{task_id} has no demonstrator {name!r} (it has: {allowed})")
    return have[name](env, noise=noise)


def register_robotics() -> bool:
    """Register Gymnasium-Robotics' ids in `gymnasium.registry` if it is installed
    (its import prints a version notice to stderr, kept out of our output)."""
    import contextlib
    import io

    try:
        with contextlib.redirect_stderr(io.StringIO()):
            import gymnasium_robotics
    except ImportError:
        return False
    gym.register_envs(gymnasium_robotics)
    return True


def make_env(task_id: str, **kwargs: Any) -> gym.Env:
    """`gymnasium.make(task_id)`, registering Gymnasium-Robotics' ids first when the
    task is not a plain Gymnasium one (ImportError if the robotics extra is missing)."""
    if (EXTRAS.get(task_id) == "robotics" or task_id not in gym.registry) and \
            not register_robotics() and EXTRAS.get(task_id) == "robotics":
        raise ImportError(f"{task_id}: needs gymnasium-robotics (pip install "
                          "'mixreplay[robotics]')")
    return gym.make(task_id, **kwargs)


__all__ = ["DEMONSTRATORS", "EXTRAS", "POINT_MAZES", "SUCCESS", "TaskDemonstrator",
           "demonstrators_for", "make", "make_env", "missing_extra", "register_robotics",
           "settings"]
