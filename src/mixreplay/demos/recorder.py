"""The keyboard recorder's game: a class fed pygame events, stepped at a fixed rate.

`Recorder` holds the game logic (keys held -> binary 5-vector, stepping, saving,
pause/restart/discard/quit) and draws the window (the game screen via
`env.render.draw_scene`, plus a side panel). `run_window` is the thin main loop. Keys are
tracked from KEYDOWN/KEYUP events, so tests drive it with posted pygame events.
"""

from __future__ import annotations

import os
import re
import time
from dataclasses import dataclass
from typing import Any

import jax
import numpy as np

os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
import pygame  # noqa: E402

from mixreplay.demos.keyboard import keys_to_action, layout_seeds  # noqa: E402
from mixreplay.env import core, render  # noqa: E402
from mixreplay.env.core import EnvParams  # noqa: E402
from mixreplay.tasks.obstacle_nav.datasets import EpisodeWriter  # noqa: E402

DIRECTION_KEYS = {
    pygame.K_LEFT: "left", pygame.K_a: "left",
    pygame.K_RIGHT: "right", pygame.K_d: "right",
    pygame.K_UP: "up", pygame.K_w: "up",
    pygame.K_DOWN: "down", pygame.K_s: "down",
}
"""Arrow keys and WASD: LEFT/A pushes -x (left on screen), UP/W pushes +y (up)."""
QUIT_KEYS = (pygame.K_ESCAPE, pygame.K_q)
KEY_HELP = (
    ("arrows / WASD", "move (hold; two for a diagonal)"),
    ("Space", "pause / resume"),
    ("R", "restart this episode (not saved)"),
    ("Backspace", "discard the last saved episode"),
    ("Esc / Q", "quit (saved episodes are kept)"),
)
START_PROMPT = "press an arrow key to start"
PANEL_BG = (34, 36, 44)
PANEL_FG = (230, 230, 230)
PANEL_DIM = (150, 155, 170)
BAR_FG = (90, 190, 110)


def operator_slug(operator: str) -> str:
    """A dataset-id-safe form of an operator's name."""
    return re.sub(r"[^a-z0-9_]+", "_", operator.lower()).strip("_") or "operator"


def window_size(display_w: int, display_h: int) -> tuple[int, int]:
    """(width, height) of the window: a square game screen plus a panel half as wide,
    filling at most 80% of the display (falls back to 1024x768 when unknown)."""
    if display_w <= 0 or display_h <= 0:
        display_w, display_h = 1024, 768
    side = int(min(display_h * 0.8, display_w * 0.8 / 1.5))
    side = max(160, min(side, 800))
    return side + side // 2, side


@dataclass
class _Episode:
    layout_index: int
    layout_seed: int
    state: Any
    obs: list
    actions: list
    rewards: list
    terminations: list
    truncations: list


class Recorder:
    """Game logic of one run of the recorder over an EpisodeWriter."""

    def __init__(
        self,
        writer: EpisodeWriter,
        *,
        operator: str,
        seed: int,
        target: int,
        params: EnvParams | None = None,
        fps: float = 10.0,
        wait_for_key: bool = True,
    ):
        self.writer = writer
        self.operator = operator
        self.seed = int(seed)
        self.target = int(target)
        self.fps = float(fps)
        self.params = params if params is not None else EnvParams()
        self.wait_for_key = wait_for_key
        self.held: set[str] = set()
        self.paused = False
        self.quit_requested = False
        self.target_reached = writer.num_steps >= self.target
        self.message = START_PROMPT if wait_for_key else ""
        self.episodes_saved = 0
        self.steps_saved = 0
        self.episodes_discarded = 0
        self.successes = sum(
            bool(e.get("success")) for e in _episode_infos(writer)
        )
        hashable = EnvParams.from_dict(self.params.to_dict())
        self._reset = jax.jit(lambda s: core.reset_to_seed(s, hashable))
        self._step = jax.jit(lambda st, a: core.step(jax.random.PRNGKey(0), st, a, hashable))
        self.episode = self._new_episode()

    # -- state

    @property
    def done(self) -> bool:
        """The recording is over (quit, or the target reached)."""
        return self.quit_requested or self.target_reached

    @property
    def started(self) -> bool:
        """The episode's clock runs (a first direction key was pressed, or no waiting)."""
        return not self.wait_for_key or self._started

    def _new_episode(self, layout_index: int | None = None) -> _Episode:
        index = self.writer.next_layout_index if layout_index is None else layout_index
        lseed = int(layout_seeds(self.seed, index, 1)[0])
        obs, state = self._reset(np.int32(lseed))
        self._started = False
        return _Episode(index, lseed, state, [np.asarray(obs)], [], [], [], [])

    def action(self) -> np.ndarray:
        """The 5-vector of the keys held now (opposite keys cancel; none is the no-op)."""
        ax = ("right" in self.held) - ("left" in self.held)
        ay = ("up" in self.held) - ("down" in self.held)
        return keys_to_action(ax, ay)

    # -- input

    def handle_event(self, event: pygame.event.Event) -> None:
        """Update held keys and act on commands."""
        if event.type == pygame.QUIT:
            self.quit_requested = True
        elif event.type == getattr(pygame, "WINDOWFOCUSLOST", -1):
            self.held.clear()  # key releases are lost while unfocused
        elif event.type == pygame.KEYDOWN:
            if event.key in DIRECTION_KEYS:
                self.held.add(DIRECTION_KEYS[event.key])
                self._started = True
            elif event.key == pygame.K_SPACE:
                self.paused = not self.paused
                self.message = "paused: Space to resume" if self.paused else ""
            elif event.key == pygame.K_r:
                self.restart()
            elif event.key == pygame.K_BACKSPACE:
                self.discard_last()
            elif event.key in QUIT_KEYS:
                self.quit_requested = True
        elif event.type == pygame.KEYUP and event.key in DIRECTION_KEYS:
            self.held.discard(DIRECTION_KEYS[event.key])

    def pump(self) -> None:
        """Handle every queued pygame event."""
        for event in pygame.event.get():
            self.handle_event(event)

    # -- commands

    def restart(self) -> None:
        """Start the current layout over; the steps so far are dropped."""
        steps = len(self.episode.actions)
        self.episode = self._new_episode(self.episode.layout_index)
        self.message = f"restarted: {steps} steps dropped"

    def discard_last(self) -> bool:
        """Remove the last saved episode from the dataset."""
        info = self.writer.last_episode_info()
        if info is None or not self.writer.discard_last_episode():
            self.message = "nothing to discard"
            return False
        self.successes -= bool(info.get("success"))
        self.episodes_discarded += 1
        self.message = f"discarded episode {info.get('id', '?')} ({info.get('total_steps')} steps)"
        return True

    # -- time

    def tick(self) -> bool:
        """Advance one step with the keys held now; True if a step was taken."""
        if self.done or self.paused:
            return False
        if not self.started and self.held:
            self._started = True  # keys held across a restart or a saved episode
        if not self.started:
            return False
        if self.message == START_PROMPT:
            self.message = ""
        ep = self.episode
        action = self.action()
        obs, state, reward, term, trunc, _ = self._step(ep.state, action)
        ep.state = state
        ep.obs.append(np.asarray(obs))
        ep.actions.append(action)
        ep.rewards.append(float(reward))
        ep.terminations.append(bool(term))
        ep.truncations.append(bool(trunc))
        if bool(term) or bool(trunc):
            self._save(ep, success=bool(term))
        return True

    def _save(self, ep: _Episode, *, success: bool) -> None:
        steps = len(ep.actions)
        self.writer.add_episode(
            np.stack(ep.obs), np.stack(ep.actions), np.asarray(ep.rewards, np.float32),
            np.asarray(ep.terminations), np.asarray(ep.truncations),
            info={"operator": self.operator, "layout_seed": ep.layout_seed,
                  "layout_index": ep.layout_index, "success": success, "steps": steps,
                  "fps": self.fps, "recorded_at": time.strftime("%Y-%m-%dT%H:%M:%S%z")},
        )
        self.successes += success
        self.episodes_saved += 1
        self.steps_saved += steps
        self.message = f"saved: {'reached the goal' if success else 'time up'} in {steps} steps"
        if self.writer.num_steps >= self.target:
            self.target_reached = True
            self.message = "target reached"
        else:
            self.episode = self._new_episode()

    # -- drawing

    def draw(self, surface: pygame.Surface) -> None:
        """Game screen on the left (square), panel on the right."""
        side, panel = split_screen(surface)
        render.draw_scene(surface.subsurface(pygame.Rect(0, 0, side, side)),
                          self.episode.state, self.params)
        if panel.width < 40:
            return
        big = _font(max(12, side // 18))
        small = _font(max(10, side // 26))
        x, y = panel.x + side // 30 + 4, side // 30 + 4
        line = big.get_linesize()

        def text(s: str, font=small, color=PANEL_FG) -> None:
            nonlocal y
            surface.blit(font.render(s, True, color), (x, y))
            y += font.get_linesize()

        text(f"operator: {self.operator}", big)
        text(f"episode {self.writer.num_episodes + 1}   step {len(self.episode.actions)}"
             f"/{self.params.max_steps}", big)
        text(f"successes: {self.successes} / {self.writer.num_episodes}")
        y += line // 3
        text(f"transitions {self.writer.num_steps} / {self.target}")
        bar = pygame.Rect(x, y, panel.width - 2 * (x - panel.x), max(8, line // 2))
        pygame.draw.rect(surface, PANEL_DIM, bar, width=1)
        frac = min(1.0, self.writer.num_steps / max(self.target, 1))
        filled = int((bar.width - 2) * frac)
        if filled > 0:
            surface.fill(BAR_FG, pygame.Rect(bar.x + 1, bar.y + 1, filled, bar.height - 2))
        y += bar.height + line // 2
        status = "PAUSED" if self.paused else ("target reached" if self.target_reached else "")
        if status:
            text(status, big, BAR_FG)
        if self.message:
            text(self.message, small, PANEL_DIM)
        y += line // 2
        for key, what in KEY_HELP:
            text(key, small, PANEL_FG)
            text("   " + what, small, PANEL_DIM)

    def summary(self) -> str:
        """What was recorded and where it is."""
        unsaved = len(self.episode.actions) if not self.target_reached else 0
        lines = [
            f"operator {self.operator}: {self.episodes_saved} episodes "
            f"({self.steps_saved} transitions) saved since the window opened"
            + (f", {self.episodes_discarded} discarded" if self.episodes_discarded else ""),
            f"dataset {self.writer.dataset_id}: {self.writer.num_episodes} episodes, "
            f"{self.writer.num_steps} / {self.target} transitions, {self.successes} successes",
            f"saved in {self.writer.path}",
            f"open it with minari.load_dataset({self.writer.dataset_id!r}) when "
            f"MINARI_DATASETS_PATH={self.writer.data_dir}",
        ]
        if self.target_reached:
            lines.insert(0, "target reached")
        if unsaved:
            lines.append(f"the unfinished episode in play ({unsaved} steps) was not saved")
        return "\n".join(lines)


_FONTS: dict[int, pygame.font.Font] = {}


def split_screen(surface: pygame.Surface) -> tuple[int, pygame.Rect]:
    """The window's layout: the side of the square game screen on the left and the
    panel on the right, both backgrounds filled (the game is drawn by the caller)."""
    w, h = surface.get_size()
    side = min(h, max(1, w * 2 // 3))
    panel = pygame.Rect(side, 0, max(0, w - side), h)
    surface.fill(PANEL_BG, panel)
    if side < h:
        surface.fill(PANEL_BG, pygame.Rect(0, side, side, h - side))
    return side, panel


def _font(size: int) -> pygame.font.Font:
    if not pygame.font.get_init():
        pygame.font.init()
    if size not in _FONTS:
        _FONTS[size] = pygame.font.Font(None, size)
    return _FONTS[size]


def _episode_infos(writer: EpisodeWriter) -> list[dict[str, Any]]:
    import json

    out = []
    for i in range(writer.num_episodes):
        try:
            with open(writer.path / "data" / str(i) / "metadata.json", encoding="utf-8") as fh:
                out.append(json.load(fh))
        except (OSError, ValueError):
            out.append({})
    return out


HEADLESS_DRIVERS = ("offscreen", "dummy")
"""SDL video drivers that show no window: recording with them would wait forever."""
HEADLESS_ENV = "MIXREPLAY_RECORD_ALLOW_HEADLESS"
"""Set to 1 to let `record` use a headless SDL driver. For tests only (they post key
events into the dummy driver's queue); nobody can play in a window that is not shown."""


class NoDisplayError(RuntimeError):
    """No window can be shown: no display, or SDL fell back to a headless driver."""


def open_window(title: str = "mixreplay record", *, allow_headless: bool = False
                ) -> pygame.Surface:
    """Open the recorder's window; NoDisplayError when it cannot be seen.

    SDL falls back to its `offscreen` driver when there is no display, and to `dummy`
    when asked; both are refused unless `allow_headless` (tests only).
    """
    try:
        pygame.display.init()
    except pygame.error as e:
        raise NoDisplayError(f"SDL found no video driver ({e})") from None
    driver = pygame.display.get_driver()
    if driver.lower() in HEADLESS_DRIVERS and not allow_headless:
        pygame.display.quit()
        raise NoDisplayError(f"SDL chose its {driver!r} video driver, which shows no window")
    pygame.font.init()
    info = pygame.display.Info()
    try:
        screen = pygame.display.set_mode(window_size(info.current_w, info.current_h),
                                         pygame.RESIZABLE)
    except pygame.error as e:
        pygame.display.quit()
        raise NoDisplayError(f"SDL cannot open a window ({e})") from None
    pygame.display.set_caption(title)
    return screen


def run_window(recorder: Recorder, *, title: str = "mixreplay record",
               screen: pygame.Surface | None = None) -> None:
    """The main loop: one step per frame at the recorder's fps, until quit or target.

    Uses `screen` (from `open_window`) or opens the window itself; closes it at the end.
    """
    if screen is None:
        screen = open_window(title)
    clock = pygame.time.Clock()
    try:
        while not recorder.done:
            for event in pygame.event.get():
                if event.type == pygame.VIDEORESIZE:
                    screen = pygame.display.set_mode((max(event.w, 240), max(event.h, 160)),
                                                     pygame.RESIZABLE)
                recorder.handle_event(event)
            recorder.tick()
            recorder.draw(screen)
            pygame.display.flip()
            clock.tick(recorder.fps)
        if recorder.target_reached:  # leave the final screen up briefly
            recorder.draw(screen)
            pygame.display.flip()
            pygame.time.wait(1000)
    finally:
        pygame.display.quit()
