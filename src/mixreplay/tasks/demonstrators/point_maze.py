"""A waypoint controller for Gymnasium-Robotics' PointMaze tasks.

The maze is read from the environment (`env.unwrapped.maze`: `maze_map`, 1 for a wall,
anything else free; `cell_xy_to_rowcol`, `cell_rowcol_to_xy`, `maze_size_scaling`).
Each step: a breadth-first search on the grid gives every free cell's distance to the
goal's cell (cached per goal cell), the path from the agent's cell follows it down,
and the target is the farthest cell centre on that path the ball reaches in a straight
line clear of the walls (the goal itself once it is in sight, or in the last cell). A
PD controller pushes towards the target; the force is clipped to the action box.
"""

from __future__ import annotations

from collections import deque
from typing import Any

import gymnasium as gym
import numpy as np

from mixreplay.tasks.demonstrators.base import TaskDemonstrator

KP = 10.0
"""Proportional gain: force per unit of distance to the target."""
KD = 1.0
"""Derivative gain: force per unit of velocity (damping)."""
CLEARANCE = 0.2
"""Half the side of the square (in cells) that must stay free along a straight line
for it to count as clear: the ball's radius with a margin."""
STEP = 0.05
"""Spacing (in cells) of the points checked along a straight line."""


class PointMazeWaypoint(TaskDemonstrator):
    """Shortest grid path to the goal's cell, then PD control on the next waypoint."""

    name = "waypoint"

    def __init__(self, env: gym.Env, *, noise: float = 0.0) -> None:
        super().__init__(env, noise=noise)
        maze = getattr(env.unwrapped, "maze", None)
        if maze is None or not hasattr(maze, "maze_map"):
            raise ValueError("waypoint: the environment has no maze (env.unwrapped.maze)")
        self.maze = maze
        self.free = np.array([[cell != 1 for cell in row] for row in maze.maze_map])
        self.scale = float(maze.maze_size_scaling)
        self.obs_space = env.observation_space
        self._field_goal: tuple[int, int] | None = None
        self._field = np.zeros(self.free.shape, dtype=np.int64)

    # ---------------------------------------------------------------- the grid
    def _cell(self, xy: np.ndarray) -> tuple[int, int]:
        """The free cell holding `xy` (the nearest free cell if it maps onto a wall)."""
        r, c = (int(v) for v in self.maze.cell_xy_to_rowcol(xy))
        rows, cols = self.free.shape
        if 0 <= r < rows and 0 <= c < cols and self.free[r, c]:
            return r, c
        cells = np.argwhere(self.free)
        centres = np.array([self.maze.cell_rowcol_to_xy(rc) for rc in cells])
        i = int(np.argmin(np.linalg.norm(centres - xy, axis=1)))
        return int(cells[i][0]), int(cells[i][1])

    def _distances(self, goal: tuple[int, int]) -> np.ndarray:
        """Grid steps from every free cell to `goal` (-1: unreachable)."""
        if self._field_goal == goal:
            return self._field
        dist = np.full(self.free.shape, -1, dtype=np.int64)
        dist[goal] = 0
        queue = deque([goal])
        rows, cols = self.free.shape
        while queue:
            r, c = queue.popleft()
            for nr, nc in ((r - 1, c), (r + 1, c), (r, c - 1), (r, c + 1)):
                if 0 <= nr < rows and 0 <= nc < cols and self.free[nr, nc] and dist[nr, nc] < 0:
                    dist[nr, nc] = dist[r, c] + 1
                    queue.append((nr, nc))
        self._field_goal, self._field = goal, dist
        return dist

    def path(self, start: tuple[int, int], goal: tuple[int, int]) -> list[tuple[int, int]]:
        """The cells of a shortest path from `start` to `goal`, both included ([start]
        if the goal cannot be reached)."""
        dist = self._distances(goal)
        cells = [start]
        if dist[start] < 0:
            return cells
        rows, cols = self.free.shape
        r, c = start
        while dist[r, c] > 0:
            for nr, nc in ((r - 1, c), (r + 1, c), (r, c - 1), (r, c + 1)):
                if 0 <= nr < rows and 0 <= nc < cols and dist[nr, nc] == dist[r, c] - 1:
                    r, c = nr, nc
                    break
            cells.append((r, c))
        return cells

    def _is_free(self, xy: np.ndarray) -> bool:
        r, c = (int(v) for v in self.maze.cell_xy_to_rowcol(xy))
        rows, cols = self.free.shape
        return 0 <= r < rows and 0 <= c < cols and bool(self.free[r, c])

    def clear(self, a: np.ndarray, b: np.ndarray) -> bool:
        """Whether the straight line from `a` to `b` keeps the ball's square free."""
        m = CLEARANCE * self.scale
        n = max(1, int(np.ceil(np.linalg.norm(b - a) / (STEP * self.scale))))
        for t in np.linspace(0.0, 1.0, n + 1)[1:]:
            p = a + t * (b - a)
            for dx, dy in ((m, m), (m, -m), (-m, m), (-m, -m)):
                if not self._is_free(p + np.array([dx, dy])):
                    return False
        return True

    # ---------------------------------------------------------------- acting
    def _parts(self, obs: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position, velocity and goal from a Dict observation or its flattened vector."""
        if not isinstance(obs, dict):
            obs = gym.spaces.unflatten(self.obs_space, np.asarray(obs))
        state = np.asarray(obs["observation"], dtype=np.float64)
        return state[:2], state[2:4], np.asarray(obs["desired_goal"], dtype=np.float64)

    def target(self, pos: np.ndarray, goal: np.ndarray) -> np.ndarray:
        """The point the controller steers to."""
        cells = self.path(self._cell(pos), self._cell(goal))
        if len(cells) == 1 or self.clear(pos, goal):
            return goal
        target = self.maze.cell_rowcol_to_xy(np.array(cells[1]))
        for cell in cells[2:]:
            centre = self.maze.cell_rowcol_to_xy(np.array(cell))
            if not self.clear(pos, centre):
                break
            target = centre
        return np.asarray(target, dtype=np.float64)

    def act(self, obs: Any) -> np.ndarray:
        pos, vel, goal = self._parts(obs)
        return KP * (self.target(pos, goal) - pos) - KD * vel
