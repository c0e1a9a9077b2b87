"""A replayed evaluation episode played back in the recorder's window, step by step.

`mixreplay episodes RUN --cell C --replay` replays the cell's checkpointed agent
(`tasks.obstacle_nav.episodes.replay_checkpoints`: the evaluation's own rollout, checked against the
saved outcomes) and opens this window on the episodes: the game screen is drawn by
`env.render.draw_scene`, as in `mixreplay record`, with the agent where the replay has
it after the step shown and its path so far; the panel names the cell, checkpoint,
layout, step, outcome and the action the agent took.

`EpisodePlayer` holds the playback (which episode, which step, playing or paused) and
is fed pygame events; `run_player` is the main loop. Every change of the step shown
is printed as one line, `layout SEED step T/N: agent X Y` (the exact float32 position
of the replay), so what the window shows can be followed in a terminal.
"""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass
from types import SimpleNamespace
from typing import Any, TextIO

import numpy as np

os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
import pygame  # noqa: E402

from mixreplay.demos.recorder import (  # noqa: E402
    BAR_FG,
    PANEL_DIM,
    PANEL_FG,
    _font,
    split_screen,
)
from mixreplay.env import render  # noqa: E402

KEY_HELP = (
    ("Space", "play / pause"),
    ("Right / Left", "one step forward / back"),
    ("Home / End", "first / last step"),
    ("N / P", "next / previous episode"),
    ("Esc / Q", "quit"),
)
QUIT_KEYS = (pygame.K_ESCAPE, pygame.K_q)
ACTION_NAMES = ("none", "left", "right", "down", "up")
"""The action vector's five entries (env.core: no-op, then the four pushes)."""


@dataclass(frozen=True)
class PlayedEpisode:
    """One episode to play back: the replay's positions and actions, and its names."""

    layout_seed: int
    positions: np.ndarray
    """(T + 1, 2) agent positions: the start, then after each step."""
    actions: np.ndarray
    """(T, 5) the actions the agent took."""
    steps: int
    """Steps until the episode ended (the goal, or the limit)."""
    goal: np.ndarray
    obstacles: np.ndarray
    outcome: str
    """Success or the failure class (`tasks.obstacle_nav.episodes.classify`)."""


class EpisodePlayer:
    """Playback of replayed episodes: the step shown, playing or paused, quit."""

    def __init__(self, episodes: list[PlayedEpisode], params: Any, *, title: str = "",
                 fps: float = 4.0, playing: bool = False, out: TextIO | None = None):
        if not episodes:
            raise ValueError("EpisodePlayer: no episodes to play")
        self.episodes = episodes
        self.params = params
        self.title = title
        self.fps = float(fps)
        self.playing = playing
        self.index = 0
        self.t = 0
        self.quit_requested = False
        self.out = sys.stdout if out is None else out
        self._shown: tuple[int, int] | None = None
        self.announce()

    @property
    def episode(self) -> PlayedEpisode:
        """The episode shown."""
        return self.episodes[self.index]

    @property
    def position(self) -> np.ndarray:
        """The agent's position after the step shown (the start at step 0)."""
        return self.episode.positions[self.t]

    # -- input

    def handle_event(self, event: pygame.event.Event) -> None:
        """Act on a key (KEY_HELP) or the window's close button."""
        if event.type == pygame.QUIT:
            self.quit_requested = True
        elif event.type == pygame.KEYDOWN:
            k = event.key
            if k == pygame.K_SPACE:
                if not self.playing and self.t >= self.episode.steps:
                    self.t = 0  # play again from the start
                self.playing = not self.playing
            elif k == pygame.K_RIGHT:
                self.playing = False
                self.seek(self.t + 1)
            elif k == pygame.K_LEFT:
                self.playing = False
                self.seek(self.t - 1)
            elif k == pygame.K_HOME:
                self.seek(0)
            elif k == pygame.K_END:
                self.seek(self.episode.steps)
            elif k in (pygame.K_n, pygame.K_PAGEDOWN):
                self.select(self.index + 1)
            elif k in (pygame.K_p, pygame.K_PAGEUP):
                self.select(self.index - 1)
            elif k in QUIT_KEYS:
                self.quit_requested = True
        self.announce()

    def seek(self, t: int) -> None:
        """Show step `t` (clipped to the episode)."""
        self.t = int(np.clip(t, 0, self.episode.steps))

    def select(self, index: int) -> None:
        """Show episode `index` (wrapping around) from its start."""
        self.index = index % len(self.episodes)
        self.t = 0

    def tick(self) -> None:
        """One frame of playback: the next step while playing; stops at the end."""
        if self.playing:
            if self.t < self.episode.steps:
                self.t += 1
            if self.t >= self.episode.steps:
                self.playing = False
        self.announce()

    def announce(self) -> None:
        """Print the step shown when it changed (module docstring)."""
        if self._shown == (self.index, self.t):
            return
        self._shown = (self.index, self.t)
        x, y = (float(v) for v in self.position)
        print(f"layout {self.episode.layout_seed} step {self.t}/{self.episode.steps}: agent "
              f"{x!r} {y!r}", file=self.out, flush=True)

    # -- drawing

    def draw(self, surface: pygame.Surface) -> None:
        """The game screen on the left (square), the panel on the right."""
        ep = self.episode
        side, panel = split_screen(surface)
        state = SimpleNamespace(agent_pos=self.position, goal_pos=ep.goal,
                                obstacle_pos=ep.obstacles)
        trail = ep.positions[: self.t + 1]
        render.draw_scene(surface.subsurface(pygame.Rect(0, 0, side, side)), state,
                          self.params, path=trail if len(trail) >= 2 else None)
        if panel.width < 40:
            return
        big = _font(max(12, side // 18))
        small = _font(max(10, side // 26))
        x, y = panel.x + side // 30 + 4, side // 30 + 4

        def text(s: str, font=small, color=PANEL_FG) -> None:
            nonlocal y
            surface.blit(font.render(s, True, color), (x, y))
            y += font.get_linesize()

        if self.title:
            text(self.title, small, PANEL_DIM)
        text(f"layout {ep.layout_seed}  ({self.index + 1}/{len(self.episodes)})", big)
        text(f"step {self.t} / {ep.steps}", big)
        text(ep.outcome.replace("_", " "), big, BAR_FG)
        if self.t < ep.steps:
            a = np.asarray(ep.actions[self.t], np.float64)
            text("next action: " + ", ".join(f"{n} {v:.2f}" for n, v in
                                             zip(ACTION_NAMES, a, strict=True)))
        text("PLAYING" if self.playing else "paused", small, PANEL_DIM)
        y += big.get_linesize() // 2
        for key, what in KEY_HELP:
            text(key, small, PANEL_FG)
            text("   " + what, small, PANEL_DIM)


def played_episodes(episodes: Any, labels: list[str]) -> list[PlayedEpisode]:
    """`PlayedEpisode`s of a `tasks.obstacle_nav.episodes.Episodes` and its outcomes."""
    return [PlayedEpisode(int(episodes.layout_seeds[i]), np.asarray(episodes.positions[i]),
                          np.asarray(episodes.actions[i]), int(episodes.steps[i]),
                          np.asarray(episodes.goal[i]), np.asarray(episodes.obstacles[i]),
                          labels[i]) for i in range(len(labels))]


def run_player(player: EpisodePlayer, *, title: str = "mixreplay episodes",
               screen: pygame.Surface | None = None) -> None:
    """The main loop: redraw at 30 frames a second, a step every 1/fps s while playing,
    until quit. Opens the recorder's window (`recorder.open_window`) unless given one."""
    from mixreplay.demos.recorder import open_window

    if screen is None:
        screen = open_window(title)
    clock = pygame.time.Clock()
    frames_per_step = max(1, round(30 / player.fps))
    frame = 0
    try:
        while not player.quit_requested:
            for event in pygame.event.get():
                if event.type == pygame.VIDEORESIZE:
                    screen = pygame.display.set_mode((max(event.w, 240), max(event.h, 160)),
                                                     pygame.RESIZABLE)
                player.handle_event(event)
            frame += 1
            if frame % frames_per_step == 0:
                player.tick()
            player.draw(screen)
            pygame.display.flip()
            clock.tick(30)
    finally:
        pygame.display.quit()
