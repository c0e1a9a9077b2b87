"""Gymnasium's own heuristics of its Box2D tasks, as demonstrators.

Both are called from Gymnasium, not copied: `lunar_lander.heuristic(env, s)` and
`bipedal_walker.BipedalWalkerHeuristics.step_heuristic(s)` (the state machine that
module's `__main__` demo drives; one fresh instance per episode).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from mixreplay.tasks.demonstrators.base import TaskDemonstrator


class LunarLanderHeuristic(TaskDemonstrator):
    """`gymnasium.envs.box2d.lunar_lander.heuristic` on the continuous lander: a PD
    controller that points the lander at the pad, hovers proportionally to its
    horizontal offset, and after leg contact only brakes the fall."""

    name = "heuristic"

    def __init__(self, env: gym.Env, *, noise: float = 0.0) -> None:
        super().__init__(env, noise=noise)
        from gymnasium.envs.box2d import lunar_lander

        if not getattr(env.unwrapped, "continuous", False):
            raise ValueError("heuristic: needs the continuous lander (LunarLanderContinuous)")
        self._heuristic = lunar_lander.heuristic

    def act(self, obs: Any) -> np.ndarray:
        return self._heuristic(self.env, np.asarray(obs))


class BipedalWalkerHeuristic(TaskDemonstrator):
    """`gymnasium.envs.box2d.bipedal_walker.BipedalWalkerHeuristics`: a three-state
    gait (stay on one leg, put the other down, push off) with PD targets on hips and
    knees. It has no notion of balance, so it falls on some terrains."""

    name = "heuristic"

    def __init__(self, env: gym.Env, *, noise: float = 0.0) -> None:
        super().__init__(env, noise=noise)
        self._machine: Any = None
        self.reset(0)

    def reset(self, seed: int) -> None:
        super().reset(seed)
        from gymnasium.envs.box2d.bipedal_walker import BipedalWalkerHeuristics

        machine = BipedalWalkerHeuristics()
        # Its last action is a class attribute that step_heuristic writes into in place
        # on the first call: give each episode its own, so no episode depends on another.
        machine.a = np.zeros(4)
        self._machine = machine

    def act(self, obs: Any) -> np.ndarray:
        return np.array(self._machine.step_heuristic(np.asarray(obs)), dtype=np.float64)
