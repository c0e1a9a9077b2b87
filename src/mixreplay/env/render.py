"""Drawing the ObstacleNav game screen with pygame (agent gold, obstacles black, goal red).

`draw_scene` paints one environment's state onto any pygame Surface (the recorder adds
its own side panel around it; the Gymnasium shell uses it for both render modes); an
agent pushed out of the view is shown as an arrow on the edge pointing at it;
`render_rgb` returns the same picture as an (H, W, 3) uint8 array.
"""

from __future__ import annotations

import os
from typing import Any

import numpy as np

os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
import pygame  # noqa: E402

BACKGROUND = (242, 240, 232)
AGENT_COLOR = (230, 180, 20)  # gold
AGENT_OUTLINE = (120, 90, 0)
OBSTACLE_COLOR = (0, 0, 0)
GOAL_COLOR = (215, 40, 40)
PATH_COLOR = (40, 110, 220)
SUCCESS_COLOR = (215, 40, 40)
DEFAULT_VIEW = 1.2
"""Half-width of the world square shown on screen: [-1.2, 1.2]^2."""


def world_to_screen(xy: Any, size_px: int, view: float = DEFAULT_VIEW) -> np.ndarray:
    """Pixel coordinates (x right, y down) of world points `xy` (..., 2) on a square screen.

    The world square [-view, view]^2 fills `size_px` x `size_px` pixels with +y up.
    """
    xy = np.asarray(xy, dtype=np.float64)
    if xy.shape[-1:] != (2,):
        raise ValueError(f"world_to_screen: xy must have a last axis of size 2, got {xy.shape}")
    scale = size_px / (2.0 * view)
    px = (xy[..., 0] + view) * scale
    py = (view - xy[..., 1]) * scale
    return np.stack([px, py], axis=-1)


def _radius_px(r: float, size_px: int, view: float) -> int:
    return max(1, int(round(r * size_px / (2.0 * view))))


def _host_state(state: Any) -> dict[str, np.ndarray]:
    out = {
        "agent_pos": np.asarray(state.agent_pos, dtype=np.float64),
        "goal_pos": np.asarray(state.goal_pos, dtype=np.float64),
        "obstacle_pos": np.asarray(state.obstacle_pos, dtype=np.float64).reshape(-1, 2),
    }
    if out["agent_pos"].shape != (2,) or out["goal_pos"].shape != (2,):
        raise ValueError(
            "draw_scene: state must be one environment's state (agent_pos of shape (2,)), "
            f"got agent_pos of shape {out['agent_pos'].shape}"
        )
    return out


def _path_points(path: Any) -> np.ndarray | None:
    if path is None:
        return None
    points = getattr(path, "waypoints", path)  # a Plan or an array of points
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 2:
        raise ValueError(f"draw_scene: path must be (k, 2) points or a Plan, got {points.shape}")
    return points


def draw_scene(
    surface: pygame.Surface,
    state: Any,
    params: Any,
    *,
    path: Any = None,
    view: float = DEFAULT_VIEW,
) -> None:
    """Paint the game screen of one environment onto the square top-left of `surface`.

    `state` is an EnvState (NumPy or JAX arrays, one environment); `path` is an
    optional (k, 2) array of world points or an oracle Plan, drawn as a polyline.
    """
    s = _host_state(state)
    size = min(surface.get_size())
    surface.fill(BACKGROUND, pygame.Rect(0, 0, size, size))

    goal_px = world_to_screen(s["goal_pos"], size, view)
    # The success disk (agent centre within agent+goal radius) as a thin ring.
    pygame.draw.circle(
        surface, SUCCESS_COLOR, goal_px, _radius_px(params.success_radius, size, view), width=1
    )
    for centre in world_to_screen(s["obstacle_pos"], size, view):
        pygame.draw.circle(
            surface, OBSTACLE_COLOR, centre, _radius_px(params.obstacle_radius, size, view)
        )
    pygame.draw.circle(surface, GOAL_COLOR, goal_px, _radius_px(params.goal_radius, size, view))

    points = _path_points(path)
    if points is not None and len(points) >= 2:
        pygame.draw.lines(
            surface, PATH_COLOR, False, world_to_screen(points, size, view).tolist(), width=2
        )
    agent_px = world_to_screen(s["agent_pos"], size, view)
    pygame.draw.circle(surface, AGENT_COLOR, agent_px, _radius_px(params.agent_radius, size, view))
    pygame.draw.circle(
        surface, AGENT_OUTLINE, agent_px, _radius_px(params.agent_radius, size, view), width=1
    )
    if np.any(np.abs(s["agent_pos"]) > view):
        _draw_edge_marker(surface, agent_px, size)


def _draw_edge_marker(surface: pygame.Surface, agent_px: np.ndarray, size: int) -> None:
    """An arrow on the screen's edge pointing at an agent pushed out of the view, so the
    player still sees where it is."""
    m = max(6.0, size / 30.0)
    at = np.clip(agent_px, m, size - m)
    d = agent_px - at
    d = d / max(float(np.linalg.norm(d)), 1e-9)
    perp = np.array([-d[1], d[0]])
    tip = at + d * m
    points = [tip, at - d * 0.6 * m + perp * 0.7 * m, at - d * 0.6 * m - perp * 0.7 * m]
    points = [(float(x), float(y)) for x, y in points]
    pygame.draw.polygon(surface, AGENT_COLOR, points)
    pygame.draw.polygon(surface, AGENT_OUTLINE, points, width=1)


def render_rgb(state: Any, params: Any, size_px: int = 400, path: Any = None) -> np.ndarray:
    """The game screen as an (size_px, size_px, 3) uint8 array (rows top to bottom)."""
    if int(size_px) < 16:
        raise ValueError(f"render_rgb: size_px must be at least 16, got {size_px}")
    surface = pygame.Surface((int(size_px), int(size_px)))
    draw_scene(surface, state, params, path=path)
    return np.ascontiguousarray(np.transpose(pygame.surfarray.array3d(surface), (1, 0, 2)))
