"""Pictures of evaluation episodes: the layout, the agent's path, the planner's certificate.

Every picture is drawn by `env.render.draw_scene` (the game screen: obstacles black,
goal red with its success ring, agent gold) with the path on top: one dot per step,
coloured by time (viridis: dark at the start, yellow at the end), the start as a ring.

- `render_tile`: one screen as an (H, W, 3) uint8 array (the report's gallery tiles).
- `episode_png`: the agent's episode and the physics planner's certificate side by side,
  success or the failure class in the title (matplotlib).
- `episode_gif`: the same two screens animated step by step (Pillow's GIF writer).
"""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

GIF_FRAME_MS = 150
"""Milliseconds per step in the animated GIFs."""
START_COLOR = (40, 110, 220)
TIME_COLORMAP = "viridis"


def _time_colors(n: int) -> np.ndarray:
    """(n, 3) uint8 colours from dark (first step) to yellow (last)."""
    import matplotlib

    cmap = matplotlib.colormaps[TIME_COLORMAP]
    return (np.asarray(cmap(np.linspace(0.0, 1.0, max(n, 1))))[:, :3] * 255).astype(np.uint8)


def render_tile(path: np.ndarray, goal: np.ndarray, obstacles: np.ndarray, params: Any,
                size: int = 240, upto: int | None = None, line: np.ndarray | None = None,
                total: int | None = None) -> np.ndarray:
    """The screen of one episode as (size, size, 3) uint8: the layout, the agent where it
    is after `upto` steps (None: the end of `path`), one dot per position of `path` up
    to there coloured by time over `total` steps (None: the path's), and `line` (k, 2)
    as a thin polyline (e.g. the oracle's shortest path)."""
    import pygame

    from mixreplay.env.render import _radius_px, draw_scene, world_to_screen

    path = np.asarray(path, np.float64)
    last = len(path) - 1 if upto is None else min(int(upto), len(path) - 1)
    surface = pygame.Surface((int(size), int(size)))
    state = SimpleNamespace(agent_pos=path[last], goal_pos=np.asarray(goal, np.float64),
                            obstacle_pos=np.asarray(obstacles, np.float64))
    draw_scene(surface, state, params, path=line if line is not None and len(line) >= 2 else None)
    colors = _time_colors(len(path) if total is None else int(total))
    px = world_to_screen(path[: last + 1], size)
    dot = max(2, _radius_px(0.018, size, 1.2))
    pygame.draw.circle(surface, START_COLOR, px[0], dot + 2, width=1)
    for i, xy in enumerate(px):
        pygame.draw.circle(surface, tuple(int(c) for c in colors[min(i, len(colors) - 1)]), xy,
                           dot)
    return np.ascontiguousarray(np.transpose(pygame.surfarray.array3d(surface), (1, 0, 2)))


def save_png(image: np.ndarray, path: str | Path) -> Path:
    """Write an (H, W, 3) uint8 array as a PNG (Pillow)."""
    from PIL import Image

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(np.asarray(image, np.uint8)).save(path, optimize=False)
    return path


def episode_png(out: str | Path, title: str, agent: dict[str, Any], certificate: dict[str, Any],
                params: Any, size: int = 360) -> Path:
    """The agent's episode beside the planner's certificate, as one PNG; the dots of
    both are coloured on one scale, step 0 to params.max_steps.

    `agent` and `certificate`: {"path": (k + 1, 2) positions, "title": text}; both share
    the layout's "goal" and "obstacles" (given in `agent`)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    goal, obstacles = agent["goal"], agent["obstacles"]
    steps = int(params.max_steps)
    fig, axes = plt.subplots(1, 2, figsize=(8.4, 4.6), constrained_layout=True)
    for ax, panel in zip(axes, (agent, certificate), strict=True):
        ax.imshow(render_tile(panel["path"], goal, obstacles, params, size, total=steps + 1))
        ax.set_title(panel["title"], fontsize=10)
        ax.set_xticks([])
        ax.set_yticks([])
    fig.suptitle(title, fontsize=11)
    norm = matplotlib.colors.Normalize(0, max(steps, 1))
    fig.colorbar(matplotlib.cm.ScalarMappable(norm=norm, cmap=TIME_COLORMAP), ax=axes,
                 shrink=0.7, label="step")
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out


def episode_gif(out: str | Path, agent: dict[str, Any], certificate: dict[str, Any],
                params: Any, size: int = 240) -> Path:
    """The agent's episode (left) and the certificate (right) animated step by step: one
    frame per step until the longer of the two ends (Pillow's GIF writer, looping)."""
    from PIL import Image

    goal, obstacles = agent["goal"], agent["obstacles"]
    n = max(len(agent["path"]), len(certificate["path"]))
    gap = np.full((size, 6, 3), 255, np.uint8)
    frames = []
    for t in range(n):
        left = render_tile(agent["path"], goal, obstacles, params, size, upto=t,
                           total=int(params.max_steps) + 1)
        right = render_tile(certificate["path"], goal, obstacles, params, size, upto=t,
                            total=int(params.max_steps) + 1)
        frames.append(Image.fromarray(np.concatenate([left, gap, right], axis=1)))
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    frames[0].save(out, save_all=True, append_images=frames[1:], duration=GIF_FRAME_MS, loop=0)
    return out
