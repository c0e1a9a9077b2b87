"""Evaluation episodes replayed step by step, and the way each failed episode failed.

A cell's evaluation (`study.evaluate`) saves per layout only whether the agent reached
the goal and in how many steps. `replay` runs the same evaluation again (the same
layouts, the same acting policy, the same noise keys, the same `lax.scan`) and keeps
every step's position and action, so an episode can be drawn and its failure named;
`check_outcomes` asserts that the replay gives the saved per-layout outcome.

Failures are classified from the replayed path by `classify` (rules in
`FailureRules`, applied in this order to an episode that did not reach the goal):

1. `closing_in`: timed out while still closing in: over the last `window` steps the
   distance to the goal fell by at least `min_progress`, and it still fell in the
   last step (more steps might have reached the goal).
2. `stuck_contact`: stuck in contact with an obstacle: in contact (surface gap below
   `contact_gap`) in at least `contact_fraction` of the last `window` steps.
3. `oscillating`: near the goal without entering it: within `near` of the goal at
   every one of the last `window` steps (circling, hovering or overshooting).
4. `heading_away`: the distance to the goal grew by at least `min_progress` over the
   last `window` steps.
5. `other`: none of these.

The cell, checkpoint and layouts are named as the run folder names them
(`study.run_folder`); a name that does not exist raises a `StudyError` naming what does.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mixreplay.fileio import read_json
from mixreplay.study.run_folder import (
    StudyError,
    cell_name,
    cell_path,
    checkpoint_name,
    chunk_path,
    read_stage,
    read_study_config,
)

SUCCESS = "success"
FAILURE_CLASSES = ("closing_in", "stuck_contact", "oscillating", "heading_away", "other")
"""The failure classes, in the order their rules are tried (module docstring)."""
OUTCOMES = (SUCCESS, *FAILURE_CLASSES)
"""Every outcome `classify` gives: success, or one failure class."""
DESCRIPTIONS = {
    SUCCESS: "reached the goal",
    "closing_in": "timed out while still closing in",
    "stuck_contact": "stuck in contact with an obstacle",
    "oscillating": "oscillating near the goal",
    "heading_away": "heading away from the goal",
    "other": "other failure",
}
"""A short phrase per outcome (figure titles, tables)."""


# ----------------------------------------------------------------------------- the rules


@dataclass(frozen=True)
class FailureRules:
    """Thresholds of the failure classes (world units; the arena is about [-1, 1]^2)."""

    window: int = 8
    """Steps at the end of the episode the rules look at (a third of the 25-step limit)."""
    min_progress: float = 0.1
    """Change of the distance to the goal over the window that counts as closing in
    (a fall of at least this) or heading away (a rise of at least this)."""
    still_closing: float = 0.005
    """Fall of the distance to the goal in the last step that counts as still closing."""
    contact_gap: float = 0.01
    """Surface gap to an obstacle below which the agent is in contact (the soft contact
    lets a pushing agent sink in, a negative gap)."""
    contact_fraction: float = 0.5
    """Share of the window's steps in contact that makes an episode stuck in contact."""
    near: float = 0.3
    """Distance to the goal within which the agent is near it (three success radii)."""

    def validate(self) -> None:
        """Raise ValueError naming the first out-of-range field."""
        if not isinstance(self.window, int) or self.window < 1:
            raise ValueError(f"window: must be an integer >= 1, got {self.window!r}")
        for name in ("min_progress", "still_closing", "near"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name}: must be >= 0, got {getattr(self, name)!r}")
        if not 0 < self.contact_fraction <= 1:
            raise ValueError(f"contact_fraction: must be in (0, 1], got {self.contact_fraction!r}")


@dataclass(frozen=True)
class Episodes:
    """Replayed episodes as NumPy arrays, leading axis: layouts."""

    layout_seeds: np.ndarray
    """(n,) int32 layout seeds."""
    positions: np.ndarray
    """(n, T + 1, 2) agent positions: the start, then after each of the T = max_steps
    steps (the evaluation keeps stepping after the goal; `steps` says where it ended)."""
    actions: np.ndarray
    """(n, T, 5) the actions taken."""
    success: np.ndarray
    """(n,) bool: reached the goal within the limit."""
    steps: np.ndarray
    """(n,) int: steps to the goal, or the limit."""
    goal: np.ndarray
    """(n, 2) goal positions."""
    obstacles: np.ndarray
    """(n, k, 2) obstacle centres."""

    def path(self, i: int) -> np.ndarray:
        """(steps + 1, 2) positions of episode i up to where it ended."""
        return self.positions[i, : int(self.steps[i]) + 1]

    def take(self, idx: Any) -> Episodes:
        """The episodes at `idx` (an index array or mask)."""
        return Episodes(*(np.asarray(getattr(self, f))[idx] for f in self.__dataclass_fields__))


def classify(episodes: Episodes, params: Any, rules: FailureRules | None = None) -> list[str]:
    """The outcome of each episode: SUCCESS or a failure class (module docstring)."""
    return [OUTCOMES[int(c)] for c in outcome_codes(episodes, params, rules)]


def outcome_codes(episodes: Episodes, params: Any, rules: FailureRules | None = None
                  ) -> np.ndarray:
    """(n,) int: each episode's outcome as its index in OUTCOMES (`classify`)."""
    rules = rules or FailureRules()
    rules.validate()
    pos = np.asarray(episodes.positions, np.float64)
    n, t1 = pos.shape[:2]
    steps = np.asarray(episodes.steps, np.int64)
    end = np.clip(steps, 1, t1 - 1)  # index of the last position of each episode
    w = np.minimum(rules.window, end)  # a window no longer than the episode
    rows = np.arange(n)
    dist = np.linalg.norm(pos - np.asarray(episodes.goal, np.float64)[:, None, :], axis=-1)
    obstacles = np.asarray(episodes.obstacles, np.float64)
    if obstacles.shape[1]:
        centre = np.linalg.norm(pos[:, :, None, :] - obstacles[:, None, :, :], axis=-1).min(-1)
        gap = centre - (float(params.agent_radius) + float(params.obstacle_radius))
    else:
        gap = np.full((n, t1), np.inf)
    t = np.arange(t1)[None, :]
    in_window = (t > (end - w)[:, None]) & (t <= end[:, None])  # the window's w positions
    progress = dist[rows, end - w] - dist[rows, end]
    last_fall = dist[rows, end - 1] - dist[rows, end]
    contact = ((gap < rules.contact_gap) & in_window).sum(1) / w
    near = np.where(in_window, dist < rules.near, True).all(1)
    return np.select(
        [np.asarray(episodes.success, bool),
         (progress >= rules.min_progress) & (last_fall > rules.still_closing),
         contact >= rules.contact_fraction, near, progress <= -rules.min_progress],
        np.arange(5), 5)


def outcome_counts(labels: list[str]) -> dict[str, int]:
    """How many episodes of each outcome (every outcome listed, zeros included)."""
    return {k: sum(1 for x in labels if x == k) for k in OUTCOMES}


# ----------------------------------------------------------------------------- replay


def _replay_one(actor_params, layout_seed, env_params, learner_cfg, sampled: bool):
    """`study.evaluate.rollout_one`: the episode's positions (start included), actions,
    success, steps and the layout's goal and obstacles."""
    import jax.numpy as jnp

    from mixreplay.study.evaluate import rollout_one

    result, start, path, actions = rollout_one(actor_params, layout_seed, env_params,
                                               learner_cfg, sampled)
    positions = jnp.concatenate([start.agent_pos[None], path], axis=0)
    return positions, actions, result.success, result.steps, start.goal_pos, \
        start.obstacle_pos


def _replay_many(stacked_params, layout_seeds, env_params, learner_cfg, sampled):
    import jax

    one = jax.vmap(_replay_one, in_axes=(None, 0, None, None, None))
    return jax.vmap(one, in_axes=(0, None, None, None, None))(
        stacked_params, layout_seeds, env_params, learner_cfg, sampled)


_JITTED: dict[str, Any] = {}


def _replay_jit():
    if "many" not in _JITTED:
        import jax

        _JITTED["many"] = jax.jit(_replay_many, static_argnums=(2, 3, 4))
    return _JITTED["many"]


def _bucket(n: int) -> int:
    return 1 << max(0, int(n) - 1).bit_length()


def replay(actor_params: Any, layout_seeds: Any, env_params: Any, learner_cfg: Any,
           policy: str = "deterministic") -> list[Episodes]:
    """Replay the evaluation of each actor in `actor_params` (a list of parameter
    pytrees of one shape) on `layout_seeds`, as `study.evaluate.evaluate` runs it with
    `policy`; one `Episodes` per actor. All actors run in one jitted call."""
    import jax
    import jax.numpy as jnp

    from mixreplay.study.evaluate import POLICIES

    if policy not in POLICIES:
        raise ValueError(f"policy: {policy!r} is not one of {list(POLICIES)}")
    if not actor_params:
        return []
    n = len(actor_params)
    # Padded to a power of two (with copies of the last actor, dropped again), so a run
    # folder whose number of checkpoints grows compiles only a few batch shapes.
    padded = [*actor_params, *[actor_params[-1]] * (_bucket(n) - n)]
    # Stacked on the host: one transfer per leaf, not one device op per actor and leaf.
    stacked = jax.tree.map(lambda *xs: np.stack([np.asarray(x) for x in xs]), *padded)
    seeds = jnp.asarray(np.asarray(layout_seeds), jnp.int32)
    pos, acts, success, steps, goal, obstacles = (np.asarray(x)[:n] for x in _replay_jit()(
        stacked, seeds, env_params, learner_cfg, policy == "sampled"))
    return [Episodes(np.asarray(seeds), pos[c], acts[c], success[c].astype(bool),
                     steps[c].astype(np.int64), goal[c], obstacles[c])
            for c in range(len(actor_params))]


def compile_replay(actor_params: Any, actors: int, layouts: int, env_params: Any,
                   learner_cfg: Any, policy: str) -> None:
    """Compile `replay`'s program for `actors` actors shaped like `actor_params` on
    `layouts` layouts with `policy` into the persistent compilation cache (nothing runs)."""
    import jax
    import jax.numpy as jnp

    stacked = jax.tree.map(lambda x: jax.ShapeDtypeStruct((_bucket(actors), *np.shape(x)),
                                                          x.dtype), actor_params)
    seeds = jax.ShapeDtypeStruct((int(layouts),), jnp.int32)
    _replay_jit().lower(stacked, seeds, env_params, learner_cfg, policy == "sampled").compile()


def check_outcomes(episodes: Episodes, saved: dict[str, list[Any]], what: str) -> None:
    """StudyError naming the first layout whose replayed outcome (success, steps) differs
    from the saved one (`saved`: a chunk record's eval_layouts entry, same layouts)."""
    success = np.asarray(saved["success"], bool)
    steps = np.asarray(saved["steps"], np.int64)
    if success.shape != episodes.success.shape:
        raise StudyError(f"{what}: {success.size} saved outcomes for "
                         f"{episodes.success.size} replayed episodes")
    bad = np.nonzero((success != episodes.success) | (steps != episodes.steps))[0]
    if bad.size:
        i = int(bad[0])
        raise StudyError(
            f"{what}: the replay of layout {int(episodes.layout_seeds[i])} gives "
            f"success={bool(episodes.success[i])}, steps={int(episodes.steps[i])}; the "
            f"evaluation saved success={bool(success[i])}, steps={int(steps[i])} "
            f"({bad.size} layouts differ)")


# ----------------------------------------------------------------------------- run folder


_CELL = re.compile(r"^p(\d*\.?\d*)_s(\d+)$")


@dataclass(frozen=True)
class CellCheckpoint:
    """One cell's checkpoint of a run folder, resolved and checked."""

    run_dir: Path
    p: float
    seed: int
    episode: int

    @property
    def cell_dir(self) -> Path:
        """The cell's folder."""
        return cell_path(self.run_dir, self.p, self.seed)

    @property
    def name(self) -> str:
        """The cell's folder name."""
        return cell_name(self.p, self.seed)

    @property
    def checkpoint_file(self) -> Path:
        """The checkpoint's file."""
        return self.cell_dir / checkpoint_name(self.episode)


def _ratios_text(cells: list[tuple[float, int]]) -> str:
    ratios = sorted({p for p, _ in cells})
    seeds = sorted({s for _, s in cells})
    seed_text = (f"{seeds[0]}-{seeds[-1]}" if seeds == list(range(seeds[0], seeds[-1] + 1))
                 else ", ".join(map(str, seeds)))
    return f"p in {{{', '.join(f'{p:g}' for p in ratios)}}}, seeds {seed_text}"


def existing_cells(run_dir: str | Path) -> list[tuple[float, int]]:
    """(p, seed) of every cell of the study's grid that has a folder."""
    cfg = read_study_config(run_dir)
    return [(p, s) for p, s in cfg.cells() if cell_path(run_dir, p, s).is_dir()]


def checkpoint_episodes(cell_dir: Path) -> list[int]:
    """Episodes of the checkpoints saved in a cell folder, ascending."""
    found = []
    for f in (cell_dir / "checkpoints").glob("ep*.msgpack"):
        digits = f.stem[2:]
        if digits.isdigit():
            found.append(int(digits))
    return sorted(found)


def resolve_checkpoint(run_dir: str | Path, cell: str, episode: int | None = None
                       ) -> CellCheckpoint:
    """The checkpoint `episode` (None: the last) of cell `cell` ("p0.5_s3" or the folder
    name "p0.5000_s3"); StudyError naming what exists if either does not."""
    run_dir = Path(run_dir)
    _check_run_folder(run_dir)
    cells = existing_cells(run_dir)
    m = _CELL.match(cell.strip())
    p = seed = None
    if m and m.group(1) not in ("", "."):
        p, seed = float(m.group(1)), int(m.group(2))
    if (p, seed) not in {(float(a), int(b)) for a, b in cells} or p is None:
        where = _ratios_text(cells) if cells else "none has a folder yet"
        raise StudyError(f"{run_dir}: no cell {cell!r} (cells are named like p0.5_s3; "
                         f"this run folder has {where})")
    assert p is not None and seed is not None
    saved = checkpoint_episodes(cell_path(run_dir, p, seed))
    if not saved:
        raise StudyError(f"{run_dir}: cell {cell_name(p, seed)} has no checkpoint yet")
    if episode is None:
        episode = saved[-1]
    if episode not in saved:
        raise StudyError(f"{run_dir}: cell {cell_name(p, seed)} has no checkpoint {episode} "
                         f"(checkpoints: {', '.join(map(str, saved))})")
    return CellCheckpoint(run_dir, p, seed, episode)


def _check_run_folder(run_dir: Path) -> None:
    from mixreplay.study.report.loading import study_variants

    read_study_config(run_dir)  # a StudyError if this is no run folder
    variants = study_variants(run_dir)
    if variants and not (run_dir / "cells").is_dir():
        names = ", ".join(v["name"] for v in variants)
        raise StudyError(f"{run_dir}: a study with variants; name one variant's folder, "
                         f"{run_dir}/variants/NAME (NAME one of {names})")


@dataclass(frozen=True)
class EvalLayouts:
    """The evaluation layouts of a run folder and the planners' verdicts on them."""

    seeds: np.ndarray
    """(n,) int layout seeds, in the evaluation's order."""
    solvable: np.ndarray
    """(n,) bool: the hard-disk oracle finds a path."""
    physics_solved: np.ndarray | None
    """(n,) bool: the physics planner found a certificate (None: not planned)."""
    physics_steps: np.ndarray | None
    """(n,) int: the certificate's steps (0 where none was found)."""

    def index(self, layout_seeds: list[int] | None) -> np.ndarray:
        """Positions of `layout_seeds` (None: all) among the evaluation layouts;
        StudyError naming the evaluation set for a seed outside it."""
        if layout_seeds is None:
            return np.arange(self.seeds.size)
        where = {int(s): i for i, s in enumerate(self.seeds)}
        for s in layout_seeds:
            if int(s) not in where:
                raise StudyError(f"layout {s} is not an evaluation layout (the evaluation "
                                 f"layouts are {_seeds_text(self.seeds)})")
        return np.asarray([where[int(s)] for s in layout_seeds], np.int64)


def _seeds_text(seeds: np.ndarray) -> str:
    s = [int(x) for x in seeds]
    if len(s) > 2 and all(b == a - 1 for a, b in zip(s, s[1:], strict=False)):
        return f"the seeds {s[0]} to {s[-1]}"
    return "the seeds " + ", ".join(map(str, s))


def eval_layouts(run_dir: str | Path) -> EvalLayouts:
    """The run folder's evaluation layouts (stages/eval_layouts.json)."""
    record = read_stage(run_dir, "eval_layouts", ("seeds", "solvable"))
    if record is None:
        raise StudyError(f"{run_dir}: the evaluation layouts stage has not run "
                         "(stages/eval_layouts.json missing)")
    planned = "physics_solved" in record
    return EvalLayouts(
        np.asarray(record["seeds"], np.int64), np.asarray(record["solvable"], bool),
        np.asarray(record["physics_solved"], bool) if planned else None,
        np.asarray(record["physics_steps"], np.int64) if planned else None)


def saved_outcomes(ckpt: CellCheckpoint, policy: str) -> dict[str, list[Any]]:
    """The per-layout outcomes the evaluation saved for a checkpoint and policy."""
    return _saved_at(ckpt.cell_dir, ckpt.episode, policy)


def _saved_at(cell_dir: Path, episode: int, policy: str) -> dict[str, list[Any]]:
    from mixreplay.study.report.loading import POLICIES

    path = chunk_path(cell_dir, episode)
    record = read_json(path, "chunk", error=StudyError)
    key = "eval_layouts" + POLICIES[policy]
    if not isinstance(record, dict) or key not in record:
        raise StudyError(f"{path}: chunk record without per-layout outcomes ({key!r})")
    return record[key]


def load_actors(run_dir: str | Path, checkpoints: list[CellCheckpoint]) -> tuple[list[Any], Any]:
    """(actor parameters of each checkpoint, the study's LearnerConfig)."""
    from mixreplay.agent.checkpoint import load_checkpoint

    learner_cfg = read_study_config(run_dir).learner_config()
    template = _checkpoint_template(learner_cfg)
    actors = [load_checkpoint(c.checkpoint_file, template)[0]["actor"] for c in checkpoints]
    return actors, learner_cfg


def _checkpoint_template(learner_cfg: Any) -> dict[str, Any]:
    """The structure and shapes of a cell's checkpoint (`study.cell`: actor and critic
    parameters), as shape-only leaves: no network is initialised."""
    import jax
    import jax.numpy as jnp

    from mixreplay.agent.ddpg import _init_learner
    from mixreplay.env.core import EnvParams

    shapes = jax.eval_shape(lambda key: _init_learner(key, EnvParams().obs_dim, learner_cfg),
                            jax.ShapeDtypeStruct((2,), jnp.uint32))
    return {"actor": shapes.actor_params, "critic": shapes.critic_params}


@dataclass(frozen=True)
class ReplayedCheckpoint:
    """One checkpoint's evaluation episodes, replayed, checked and classified."""

    checkpoint: CellCheckpoint
    policy: str
    episodes: Episodes
    labels: list[str]


def replay_checkpoints(run_dir: str | Path, checkpoints: list[CellCheckpoint],
                       policy: str = "deterministic", layout_seeds: list[int] | None = None,
                       max_steps: int | None = None, check: bool = True,
                       rules: FailureRules | None = None) -> list[ReplayedCheckpoint]:
    """Replay, check (`check_outcomes`, at the study's own episode limit) and classify
    the evaluation episodes of each checkpoint; `layout_seeds` picks some of the
    evaluation layouts (None: all), `max_steps` another episode limit."""
    from mixreplay.env.core import EnvParams

    layouts = eval_layouts(run_dir)
    idx = layouts.index(layout_seeds)
    env_params = EnvParams() if max_steps is None else EnvParams(max_steps=int(max_steps))
    actors, learner_cfg = load_actors(run_dir, checkpoints)
    replayed = replay(actors, layouts.seeds[idx], env_params, learner_cfg, policy)
    same_limit = env_params.max_steps == EnvParams().max_steps
    out = []
    for ckpt, eps in zip(checkpoints, replayed, strict=True):
        if check and same_limit:
            saved = saved_outcomes(ckpt, policy)
            check_outcomes(eps, {k: np.asarray(v)[idx].tolist() for k, v in saved.items()},
                           f"cell {ckpt.name}, checkpoint {ckpt.episode}, {policy} policy")
        out.append(ReplayedCheckpoint(ckpt, policy, eps, classify(eps, env_params, rules)))
    return out


# ----------------------------------------------------------------------------- cell files


CELL_EPISODES_FILE = "episodes.safetensors"
"""In a finished ObstacleNav cell's folder: its evaluation episodes replayed at every
checkpoint with the study's headline policy (`write_cell_episodes`), so a report reads
them instead of replaying them."""
CELL_EPISODES_VERSION = 1
"""Version of the cell file's format and of the code that makes it."""
_FINAL_FIELDS = ("positions", "actions", "goal", "obstacles")


def cell_episodes_key(policy: str, layout_seeds: Any) -> dict[str, Any]:
    """What decides a cell file's content besides the checkpoints themselves: the format,
    the policy, the environment's numbers, the failure rules and the layouts."""
    import dataclasses

    from mixreplay.env.core import EnvParams

    return {"version": CELL_EPISODES_VERSION, "policy": policy, "env": EnvParams().to_dict(),
            "rules": dataclasses.asdict(FailureRules()),
            "layouts": [int(x) for x in np.asarray(layout_seeds)]}


def write_cell_episodes(cell_dir: str | Path, checkpoints: list[tuple[int, str]],
                        layout_seeds: Any, learner_cfg: Any, policy: str) -> Path | None:
    """Replay the evaluation episodes of one cell at each of its `checkpoints` ((episode,
    content hash), ascending) on `layout_seeds` with `policy`, check each against the
    outcomes its chunk saved (`check_outcomes`), classify them (`classify`), and write
    them to the cell's CELL_EPISODES_FILE: every checkpoint's outcome codes (index in
    OUTCOMES), success and steps, and the last checkpoint's episodes whole. Reads only
    the cell's own folder (a Ray task's cell runs in a scratch folder). None (nothing
    written) without checkpoints."""
    from safetensors.numpy import save

    from mixreplay.agent.checkpoint import load_checkpoint
    from mixreplay.env.core import EnvParams
    from mixreplay.fileio import atomic_write_bytes

    if not checkpoints:
        return None
    cell_dir = Path(cell_dir)
    env_params = EnvParams()
    template = _checkpoint_template(learner_cfg)
    actors = [load_checkpoint(cell_dir / checkpoint_name(ep), template)[0]["actor"]
              for ep, _ in checkpoints]
    replayed = replay(actors, layout_seeds, env_params, learner_cfg, policy)
    for (ep, _), eps in zip(checkpoints, replayed, strict=True):
        check_outcomes(eps, _saved_at(cell_dir, ep, policy),
                       f"cell {cell_dir.name}, checkpoint {ep}, {policy} policy")
    codes = [outcome_codes(eps, env_params) for eps in replayed]
    last = replayed[-1]
    tensors = {"codes": np.asarray(codes, np.int8),
               "success": np.stack([e.success for e in replayed]).astype(np.uint8),
               "steps": np.stack([e.steps for e in replayed]).astype(np.int64),
               **{f"final_{f}": np.ascontiguousarray(getattr(last, f)) for f in _FINAL_FIELDS}}
    # One metadata entry: safetensors writes a map of several in no fixed order, and the
    # file must be the same bytes whenever it is made.
    meta = {"episodes": json.dumps({"key": cell_episodes_key(policy, last.layout_seeds),
                                    "checkpoints": [[int(ep), str(h)] for ep, h in checkpoints]},
                                   sort_keys=True)}
    path = cell_dir / CELL_EPISODES_FILE
    atomic_write_bytes(path, save(tensors, metadata=meta))
    return path


@dataclass(frozen=True)
class CellEpisodes:
    """A cell file's content (`read_cell_episodes`)."""

    checkpoints: list[tuple[int, str]]
    """(episode, content hash) of each replayed checkpoint, ascending."""
    codes: np.ndarray
    """(checkpoints, layouts) index of each episode's outcome in OUTCOMES."""
    success: np.ndarray
    """(checkpoints, layouts) bool."""
    steps: np.ndarray
    """(checkpoints, layouts) int64."""
    final: Episodes
    """The last checkpoint's episodes."""


def read_cell_episodes(cell_dir: Path, policy: str, layout_seeds: Any) -> CellEpisodes | None:
    """The cell's CELL_EPISODES_FILE if it is there, readable and made with this `policy`,
    these layouts and this code (`cell_episodes_key`); else None (replay instead)."""
    from safetensors import safe_open

    path = Path(cell_dir) / CELL_EPISODES_FILE
    if not path.is_file():
        return None
    try:
        with safe_open(str(path), framework="numpy") as f:
            meta = json.loads((f.metadata() or {}).get("episodes", "{}"))
            if meta.get("key") != cell_episodes_key(policy, layout_seeds):
                return None
            t = {k: f.get_tensor(k) for k in f.keys()}  # noqa: SIM118 (not a dict)
        checkpoints = [(int(ep), str(h)) for ep, h in meta["checkpoints"]]
        seeds = np.asarray(layout_seeds, np.int32)
        final = Episodes(seeds, *(t[f"final_{f}"] for f in _FINAL_FIELDS[:2]),
                         t["success"][-1].astype(bool), t["steps"][-1],
                         *(t[f"final_{f}"] for f in _FINAL_FIELDS[2:]))
        codes = t["codes"].astype(np.int64)
        if not (codes.shape == t["success"].shape == t["steps"].shape
                == (len(checkpoints), seeds.size)) or codes.min() < 0 \
                or codes.max() >= len(OUTCOMES):
            return None
    except Exception:  # a damaged or foreign file: replay instead
        return None
    return CellEpisodes(checkpoints, codes, t["success"].astype(bool), t["steps"], final)


# ----------------------------------------------------------------------------- certificates


def certificates(layout_seeds: Any, env_params: Any = None) -> tuple[np.ndarray, list[np.ndarray]]:
    """The physics planner's certificate per layout: (solved (n,), paths: (k + 1, 2)
    positions from the start to where the certificate reaches the goal, or its best
    attempt's whole path where it found none)."""
    from mixreplay.env.core import EnvParams
    from mixreplay.env.physics_planner import plan_physics

    env_params = env_params or EnvParams()
    seeds = np.asarray(layout_seeds, np.int64)
    plan = plan_physics(seeds, env_params)
    return np.asarray(plan.solved, bool), certificate_paths(seeds, plan, env_params)


def certificate_paths(layout_seeds: Any, plan: Any, env_params: Any) -> list[np.ndarray]:
    """The positions of each layout's certificate in `plan` (a `PhysicsPlan` of
    `layout_seeds`): (k + 1, 2) from the start to where it reaches the goal, or the best
    attempt's whole path where none was found."""
    import jax.numpy as jnp

    from mixreplay.env.physics_planner import layout_states

    seeds = np.asarray(layout_seeds, np.int64)
    positions = np.asarray(_certificate_positions(layout_states(seeds, env_params),
                                                  jnp.asarray(plan.actions, jnp.int32),
                                                  env_params))
    paths = []
    for i in range(seeds.size):
        k = int(plan.steps[i]) if bool(plan.solved[i]) else positions.shape[1] - 1
        paths.append(positions[i, : k + 1])
    return paths


def certificates_record(layout_seeds: Any, plan: Any, env_params: Any) -> dict[str, Any]:
    """What `stages/eval_layouts_certificates.json` holds (`run_folder`): per layout the
    planner's verdict, its action ids and the positions of its certificate."""
    import dataclasses

    from mixreplay.env.physics_planner import PlannerSettings

    paths = certificate_paths(layout_seeds, plan, env_params)
    return {"env": env_params.to_dict(), "planner": dataclasses.asdict(PlannerSettings()),
            "seeds": [int(s) for s in layout_seeds],
            "solved": [bool(x) for x in plan.solved],
            "actions": np.asarray(plan.actions, np.int64).tolist(),
            "paths": [np.asarray(p, np.float64).tolist() for p in paths]}


def stage_certificates(run_dir: str | Path, env_params: Any = None
                       ) -> dict[int, tuple[bool, np.ndarray]] | None:
    """{layout seed: (solved, certificate positions)} the evaluation layouts stage kept
    (`certificates_record`), None when the run folder has no such file or it was made
    with other environment or planner settings (a run folder of an older version; a
    variant reads its parent's)."""
    import dataclasses

    from mixreplay.env.core import EnvParams
    from mixreplay.env.physics_planner import PlannerSettings
    from mixreplay.study.run_folder import certificates_path

    env_params = env_params or EnvParams()
    run_dir = Path(run_dir)
    study = read_json(run_dir / "study.json", "study config", error=StudyError) \
        if (run_dir / "study.json").exists() else {}
    parent = study.get("parent") if isinstance(study, dict) else None
    for folder in [run_dir, *([run_dir / parent] if isinstance(parent, str) else [])]:
        path = certificates_path(folder)
        if not path.exists():
            continue
        try:
            record = read_json(path, "certificates", error=StudyError)
        except StudyError:
            return None
        if (record.get("env") != env_params.to_dict()
                or record.get("planner") != dataclasses.asdict(PlannerSettings())):
            return None
        return {int(s): (bool(ok), np.asarray(p, np.float64)) for s, ok, p in
                zip(record["seeds"], record["solved"], record["paths"], strict=True)}
    return None


def _certificate_positions(states, action_ids, env_params):
    if "cert" not in _JITTED:
        import jax

        _JITTED["cert"] = jax.jit(_certificate_batch, static_argnums=2)
    return _JITTED["cert"](states, action_ids, env_params)


def _certificate_batch(states, action_ids, env_params):
    import jax
    import jax.numpy as jnp

    from mixreplay.env import core
    from mixreplay.env.physics_planner import ACTIONS

    acts = jnp.asarray(ACTIONS)[action_ids]
    key = jax.random.PRNGKey(0)

    def one(s, a):
        def body(st, act):
            _, st2, _, _, _, _ = core.step(key, st, act, env_params)
            return st2, st2.agent_pos

        _, path = jax.lax.scan(body, s, a)
        return jnp.concatenate([s.agent_pos[None], path], axis=0)

    return jax.vmap(one)(states, acts)


def straight_segment_blocked(start: np.ndarray, goal: np.ndarray, obstacles: np.ndarray,
                             params: Any) -> np.ndarray:
    """(n,) bool: the straight segment from start to goal passes through an obstacle's
    contact disk (radius agent + obstacle)."""
    start, goal = np.asarray(start, float), np.asarray(goal, float)
    obstacles = np.asarray(obstacles, float)
    d = goal - start
    length2 = np.maximum((d * d).sum(-1), 1e-12)
    rel = obstacles - start[:, None, :]
    t = np.clip((rel * d[:, None, :]).sum(-1) / length2[:, None], 0.0, 1.0)
    closest = start[:, None, :] + t[..., None] * d[:, None, :]
    gap = np.linalg.norm(obstacles - closest, axis=-1)
    return (gap < float(params.agent_radius) + float(params.obstacle_radius)).any(-1)


def fmt_rate(k: int, n: int) -> str:
    """'k/n (pct %)'."""
    return f"{k}/{n} ({100.0 * k / n:.0f} %)" if n else "0/0"


__all__ = [
    "DESCRIPTIONS", "FAILURE_CLASSES", "OUTCOMES", "SUCCESS", "CellCheckpoint", "EvalLayouts",
    "Episodes", "FailureRules", "ReplayedCheckpoint", "certificates", "check_outcomes",
    "checkpoint_episodes", "classify", "eval_layouts", "existing_cells", "fmt_rate",
    "load_actors", "outcome_counts", "replay", "replay_checkpoints", "resolve_checkpoint",
    "saved_outcomes", "stage_certificates", "straight_segment_blocked", "certificate_paths",
    "certificates_record",
]
