"""The keyboard recorder for Gymnasium tasks with a declared key map.

As `gymnasium.utils.play` does, a task declares which keys act how (`KEY_MAPS`): the
action is the task's no-op plus the contribution of every key held, clipped to the
action box (e.g. UP fires LunarLanderContinuous' main engine, LEFT and RIGHT its side
engines). `TaskRecorder` holds the game logic (keys held -> action, stepping at a fixed
rate, pause/restart/discard/quit) and draws the window: the environment's own
`rgb_array` frame (Box2D, classic control), or a top-down drawing of the maze for the
PointMaze tasks (their MuJoCo renderer needs OpenGL); `recorder.run_window` is the loop.

Episode i of a dataset is reset with seed --seed + i. After every finished episode the
whole dataset is rebuilt with `minari.create_dataset_from_buffers` in a hidden folder
and renamed into place (`record_task.move_into_place`), so every finished episode is on
disk before the next starts and a kill leaves the last complete dataset. Running the
command again loads the dataset and appends to it.
"""

from __future__ import annotations

import dataclasses
import os
import shutil
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np

os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
import pygame  # noqa: E402

from mixreplay.data.datasets.paths import (  # noqa: E402
    META_KEY,
    METADATA_FILE,
    DatasetError,
    dataset_path,
)
from mixreplay.demos import record_task  # noqa: E402
from mixreplay.fileio import hold_lock, read_json, write_json  # noqa: E402
from mixreplay.tasks import demonstrators  # noqa: E402


@dataclasses.dataclass(frozen=True)
class KeyMap:
    """How the keyboard acts on one task."""

    noop: tuple[float, ...]
    """The action with no key held."""
    keys: dict[str, tuple[float, ...]]
    """pygame key name (`pygame.key.name`) -> what holding it adds to the action."""
    help: tuple[tuple[str, str], ...]
    """(keys, effect) lines for the window's panel."""

    def action(self, held: set[str], low: np.ndarray, high: np.ndarray) -> np.ndarray:
        """The action for the keys `held`, clipped to [low, high], as float32."""
        a = np.array(self.noop, dtype=np.float64)
        for name in sorted(held):
            if name in self.keys:
                a = a + np.array(self.keys[name], dtype=np.float64)
        return np.clip(a, low, high).astype(np.float32)


_ARROWS_2D = {"left": (-1.0, 0.0), "a": (-1.0, 0.0), "right": (1.0, 0.0), "d": (1.0, 0.0),
              "up": (0.0, 1.0), "w": (0.0, 1.0), "down": (0.0, -1.0), "s": (0.0, -1.0)}
KEY_MAPS: dict[str, KeyMap] = {
    "LunarLanderContinuous-v3": KeyMap(
        (-1.0, 0.0),
        {"up": (2.0, 0.0), "w": (2.0, 0.0), "left": (0.0, -1.0), "a": (0.0, -1.0),
         "right": (0.0, 1.0), "d": (0.0, 1.0)},
        (("UP / W", "main engine"), ("LEFT / A", "left side engine (tilts left)"),
         ("RIGHT / D", "right side engine (tilts right)"))),
    "MountainCarContinuous-v0": KeyMap(
        (0.0,), {"left": (-1.0,), "a": (-1.0,), "right": (1.0,), "d": (1.0,)},
        (("LEFT / A", "push left"), ("RIGHT / D", "push right"))),
    **{task_id: KeyMap((0.0, 0.0), _ARROWS_2D,
                       (("arrows / WASD", "push the ball (two for a diagonal)"),))
       for task_id in demonstrators.POINT_MAZES},
}
"""The tasks the keyboard recorder plays, with their key maps."""
CONTROL_HELP = (("Space", "pause / resume"), ("R", "restart this episode (not saved)"),
                ("Backspace", "discard the last saved episode"),
                ("Esc / Q", "quit (saved episodes are kept)"))
PANEL_BG = (34, 36, 44)
PANEL_FG = (230, 230, 230)
PANEL_DIM = (150, 155, 170)


@dataclasses.dataclass
class _Episode:
    seed: int
    obs: list
    actions: list
    rewards: list
    terminations: list
    truncations: list
    info_success: bool = False


def default_dataset(task_id: str, operator_slug: str) -> str:
    """The default dataset id of an operator's recording of `task_id`."""
    return f"mixreplay/human-{operator_slug}-{task_id.rsplit('-v', 1)[0].lower()}-v0"


class TaskRecorder:
    """Game logic of one run of the keyboard recorder on a Gymnasium task."""

    def __init__(self, task_id: str, dataset_id: str, *, operator: str,
                 data_dir: str | os.PathLike, seed: int = 0, target: int = 100_000,
                 fps: float | None = None, wait_for_key: bool = True) -> None:
        if task_id not in KEY_MAPS:
            raise DatasetError(f"{task_id}: no key map (tasks with one: "
                               + ", ".join(k for k in KEY_MAPS if "Dense" not in k) + ")")
        self.task_id, self.dataset_id, self.operator = task_id, dataset_id, operator
        self.key_map = KEY_MAPS[task_id]
        self.maze = task_id in demonstrators.POINT_MAZES
        self.env = demonstrators.make_env(task_id, **({} if self.maze else
                                                      {"render_mode": "rgb_array"}))
        self.low = self.env.action_space.low
        self.high = self.env.action_space.high
        self.fps = float(fps or self.env.metadata.get("render_fps") or 30)
        self.root = Path(data_dir).absolute()
        self.path = dataset_path(dataset_id, self.root)
        self.seed, self.target, self.wait_for_key = int(seed), int(target), wait_for_key
        self.rule = demonstrators.SUCCESS[task_id]
        self.root.mkdir(parents=True, exist_ok=True)
        self._lock = hold_lock(self.root / f".{dataset_id.replace('/', '__')}.lock",
                               f"{self.path}: another process is recording this dataset",
                               error=DatasetError)
        try:
            record_task.remove_stale_partials(self.root, dataset_id)
            self.saved: list[_Episode] = self._load()
        except BaseException:
            self.close()
            raise
        self.held: set[str] = set()
        self.paused = self.quit_requested = False
        self.discarded = 0
        self.message = "press a key to start" if wait_for_key else ""
        self.started = not wait_for_key
        self.episode = self._new_episode()

    # -- the dataset
    def _load(self) -> list[_Episode]:
        """The episodes of an existing recording (refused if it is not one of this task)."""
        if not self.path.exists():
            return []
        meta = read_json(self.path / "data" / METADATA_FILE, "Minari metadata",
                         error=DatasetError)
        ours = meta.get(META_KEY) or {}
        if ours.get("env_id") != self.task_id or ours.get("source") != "human":
            raise DatasetError(f"{self.path}: not a keyboard recording of {self.task_id} "
                               "(give another --dataset)")
        import minari

        with record_task.datasets_path(self.root):
            ds = minari.load_dataset(self.dataset_id)
        out = []
        for i, ep in enumerate(ds.iterate_episodes()):
            obs = ep.observations
            n = len(ep.rewards)
            rows = ([{k: v[t] for k, v in obs.items()} for t in range(n + 1)]
                    if isinstance(obs, dict) else list(obs))
            out.append(_Episode(int(ours.get("episode_seed", 0)) + i, rows, list(ep.actions),
                                list(ep.rewards), list(ep.terminations),
                                list(ep.truncations),
                                bool(ours.get("info_success", [False] * (i + 1))[i])))
        if out:
            self.seed = int(ours.get("episode_seed", self.seed))
        return out

    @property
    def steps_saved(self) -> int:
        return sum(len(e.rewards) for e in self.saved)

    @property
    def target_reached(self) -> bool:
        return self.steps_saved >= self.target

    @property
    def done(self) -> bool:
        """The recording is over (quit, or the target reached)."""
        return self.quit_requested or self.target_reached

    def _success(self, ep: _Episode) -> bool:
        return self.rule.decide(bool(ep.terminations[-1]), float(np.sum(ep.rewards)),
                                ep.info_success)

    def _write(self) -> None:
        """Rebuild the dataset from the saved episodes in a hidden folder, rename it in."""
        import minari
        from minari.data_collector import EpisodeBuffer

        import mixreplay

        build = self.root / f".{self.dataset_id.replace('/', '__')}{record_task.PARTIAL}" \
            f"{os.getpid()}"
        shutil.rmtree(build, ignore_errors=True)
        build.mkdir(parents=True)
        if not self.saved:  # every episode discarded: no dataset
            shutil.rmtree(self.path, ignore_errors=True)
            shutil.rmtree(build, ignore_errors=True)
            return
        buffers = []
        for i, ep in enumerate(self.saved):
            obs: Any = ep.obs
            if isinstance(obs[0], dict):
                obs = {k: [o[k] for o in ep.obs] for k in obs[0]}
            buffers.append(EpisodeBuffer(id=i, seed=ep.seed, observations=obs,
                                         actions=list(ep.actions), rewards=list(ep.rewards),
                                         terminations=list(ep.terminations),
                                         truncations=list(ep.truncations), infos={}))
        try:
            with record_task.datasets_path(build), warnings.catch_warnings():
                warnings.simplefilter("ignore", UserWarning)
                minari.create_dataset_from_buffers(
                    self.dataset_id, buffers, env=self.task_id,
                    algorithm_name="keyboard (mixreplay record --env)", author=self.operator,
                    description=f"{self.task_id} episodes played at the keyboard by "
                                f"{self.operator}")
            meta_path = build / self.dataset_id / "data" / METADATA_FILE
            meta = read_json(meta_path, "Minari metadata", error=DatasetError)
            now = time.strftime("%Y-%m-%dT%H:%M:%S%z")
            old = {}
            if self.path.exists():
                old = read_json(self.path / "data" / METADATA_FILE, "Minari metadata",
                                error=DatasetError).get(META_KEY) or {}
            meta[META_KEY] = {
                "source": "human", "operator": self.operator, "operators": [self.operator],
                "env_id": self.task_id, "episode_seed": self.seed,
                "key_map": {k: list(v) for k, v in self.key_map.keys.items()},
                "noop": list(self.key_map.noop), "fps": self.fps,
                "package_version": mixreplay.__version__,
                "created": old.get("created", now), "updated": now,
                "episodes_written": len(self.saved),
                "successes": sum(self._success(e) for e in self.saved),
                "success_rule": self.rule.to_dict(),
                "info_success": [e.info_success for e in self.saved]}
            write_json(meta_path, meta, indent=1, sort_keys=False, trailing_newline=False)
            record_task.move_into_place(build, self.dataset_id, self.path, self.root)
        finally:
            shutil.rmtree(build, ignore_errors=True)

    # -- the game
    def _new_episode(self) -> _Episode:
        seed = self.seed + len(self.saved)
        obs, info = self.env.reset(seed=seed)
        return _Episode(seed, [obs], [], [], [], [],
                        bool(info.get("success", info.get("is_success", False))))

    def action(self) -> np.ndarray:
        """The action of the keys held now."""
        return self.key_map.action(self.held, self.low, self.high)

    def key_down(self, name: str) -> None:
        """A key was pressed (its `pygame.key.name`)."""
        if name in ("escape", "q"):
            self.quit_requested = True
        elif name == "space":
            self.paused = not self.paused
            self.message = "paused" if self.paused else ""
        elif name == "r":
            self.restart()
        elif name == "backspace":
            self.discard_last()
        elif name in self.key_map.keys:
            self.held.add(name)
            if not self.started:
                self.started, self.message = True, ""

    def key_up(self, name: str) -> None:
        """A key was released."""
        self.held.discard(name)

    def handle_event(self, event: pygame.event.Event) -> None:
        """Feed one pygame event."""
        if event.type == pygame.QUIT:
            self.quit_requested = True
        elif event.type == pygame.KEYDOWN:
            self.key_down(pygame.key.name(event.key))
        elif event.type == pygame.KEYUP:
            self.key_up(pygame.key.name(event.key))

    def restart(self) -> None:
        """Start the episode in play over (nothing saved)."""
        self.episode = self._new_episode()
        self.message = "episode restarted"

    def discard_last(self) -> bool:
        """Delete the last saved episode from the dataset (False if there is none)."""
        if not self.saved:
            self.message = "no saved episode to discard"
            return False
        self.saved.pop()
        self.discarded += 1
        self._write()
        self.episode = self._new_episode()
        self.message = "last episode discarded"
        return True

    def tick(self) -> bool:
        """One environment step with the keys held (none while waiting or paused);
        True if an episode finished and was saved."""
        if self.done or self.paused or not self.started:
            return False
        ep = self.episode
        action = self.action()
        obs, reward, terminated, truncated, info = self.env.step(action)
        ep.obs.append(obs)
        ep.actions.append(action)
        ep.rewards.append(float(reward))
        ep.terminations.append(bool(terminated))
        ep.truncations.append(bool(truncated))
        ep.info_success = ep.info_success or bool(info.get("success",
                                                          info.get("is_success", False)))
        if not (terminated or truncated):
            return False
        self.saved.append(ep)
        self._write()
        self.message = "success!" if self._success(ep) else "episode over"
        self.started = not self.wait_for_key
        self.held.clear()
        if not self.target_reached:
            self.episode = self._new_episode()
        return True

    # -- drawing
    def frame(self) -> np.ndarray:
        """The game screen as an RGB array (H, W, 3)."""
        if not self.maze:
            return np.asarray(self.env.render())
        maze = self.env.unwrapped.maze
        free = np.array([[c != 1 for c in row] for row in maze.maze_map])
        cell = 48
        img = np.zeros((free.shape[0] * cell, free.shape[1] * cell, 3), dtype=np.uint8)
        img[:] = (40, 40, 40)
        for r, c in np.argwhere(free):
            img[r * cell:(r + 1) * cell, c * cell:(c + 1) * cell] = (235, 235, 225)

        def dot(xy: np.ndarray, radius: float, color: tuple[int, int, int]) -> None:
            col = (xy[0] + maze.x_map_center) / maze.maze_size_scaling * cell
            row = (maze.y_map_center - xy[1]) / maze.maze_size_scaling * cell
            yy, xx = np.ogrid[:img.shape[0], :img.shape[1]]
            img[(yy - row) ** 2 + (xx - col) ** 2 <= (radius * cell) ** 2] = color

        obs = self.episode.obs[-1]
        dot(np.asarray(obs["desired_goal"]), 0.45 / maze.maze_size_scaling, (230, 90, 80))
        dot(np.asarray(obs["achieved_goal"]), 0.1 / maze.maze_size_scaling * 1.5,
            (220, 170, 30))
        return img

    def draw(self, surface: pygame.Surface) -> None:
        """The game screen on the left, the panel on the right."""
        w, h = surface.get_size()
        frame = self.frame()
        fh, fw = frame.shape[:2]
        scale = min(w * 2 / 3 / fw, h / fh)
        game = pygame.surfarray.make_surface(np.ascontiguousarray(frame.swapaxes(0, 1)))
        game = pygame.transform.smoothscale(game, (max(1, int(fw * scale)),
                                                   max(1, int(fh * scale))))
        surface.fill(PANEL_BG)
        surface.blit(game, (0, 0))
        from mixreplay.demos.recorder import _font

        x, y = int(fw * scale) + 12, 12
        for line, color in self._panel_lines():
            surface.blit(_font(22).render(line, True, color), (x, y))
            y += 22

    def _panel_lines(self) -> list[tuple[str, tuple[int, int, int]]]:
        lines = [(self.task_id, PANEL_FG),
                 (f"episode {len(self.saved) + 1} (seed {self.episode.seed}), "
                  f"step {len(self.episode.rewards)}", PANEL_FG),
                 (f"saved {self.steps_saved} / {self.target} transitions", PANEL_FG),
                 (f"successes {sum(self._success(e) for e in self.saved)} of "
                  f"{len(self.saved)}", PANEL_FG),
                 (self.message, (120, 220, 140)), ("", PANEL_DIM)]
        lines += [(f"{k}: {v}", PANEL_DIM) for k, v in self.key_map.help + CONTROL_HELP]
        return lines

    def summary(self) -> str:
        """One line: what was recorded and where it went."""
        return (f"{len(self.saved)} episodes, {self.steps_saved} transitions, "
                f"{sum(self._success(e) for e in self.saved)} successes "
                f"({self.discarded} discarded) in {self.path}")

    def close(self) -> None:
        """Close the environment and release the dataset's lock."""
        self.env.close()
        self._lock.close()
