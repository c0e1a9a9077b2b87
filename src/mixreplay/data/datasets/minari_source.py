"""Any local Minari dataset as demonstrations or self-exploration of a task.

`load_minari_transitions(dataset_id, task, source=...)` opens a dataset that
`minari list` shows (under `MINARI_DATASETS_PATH`, else `~/.minari/datasets`; or under
`data_dir`) and flattens its episodes, in order, to one `Transition` batch:
obs = observations[:-1], next_obs = observations[1:], Minari's per-step terminations and
truncations kept apart, Dict and Tuple observations flattened by
`tasks.gymnasium_task.flatten_obs` (the order the task's own episodes use). `describe`
sums a dataset up for reports.

Refused with a `DatasetError` naming the dataset, the field and what was expected, before
any episode is read: an unknown id (the local ones are listed), a dataset without
actions, an observation or action space unlike the task's, an environment id other than
the task's; then, before anything is returned, an episode with missing actions or
non-finite values (the field and the first such episode are named). Minari keeps its
metadata and spaces as JSON and its steps as Arrow or HDF5 arrays: nothing is unpickled.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, Literal

import gymnasium as gym
import numpy as np

from mixreplay.data.datasets.paths import DatasetError, check_dataset_id
from mixreplay.data.transition import SOURCE_DEMO, SOURCE_SELF, Transition
from mixreplay.tasks.gymnasium_task import flatten_obs_batch
from mixreplay.tasks.spec import SuccessRule

MINARI_SOURCES = {"demos": SOURCE_DEMO, "exploration": SOURCE_SELF}
"""What a dataset serves as, and the source flag its transitions get."""


def minari_root(data_dir: str | os.PathLike | None = None) -> Path:
    """Where local Minari datasets live: `data_dir`, else `$MINARI_DATASETS_PATH`, else
    `~/.minari/datasets` (Minari's own default)."""
    if data_dir is not None:
        return Path(data_dir)
    env = os.environ.get("MINARI_DATASETS_PATH")
    return Path(env) if env else Path.home() / ".minari" / "datasets"


def local_minari_ids(data_dir: str | os.PathLike | None = None) -> list[str]:
    """The ids of the datasets under `minari_root(data_dir)` (a directory holding a
    `data/metadata.json`; namespaces are subdirectories), sorted."""
    root = minari_root(data_dir)
    if not root.is_dir():
        return []
    found = []
    for meta in root.rglob("data/metadata.json"):
        rel = meta.parent.parent.relative_to(root)
        if rel.parts and not any(p.startswith(".") for p in rel.parts):
            found.append(rel.as_posix())
    return sorted(found)


def _data_path(dataset_id: str, data_dir: str | os.PathLike | None) -> Path:
    check_dataset_id(dataset_id)
    data = minari_root(data_dir) / dataset_id / "data"
    if not (data / "metadata.json").is_file():
        local = local_minari_ids(data_dir)
        listing = ", ".join(local) if local else "none"
        raise DatasetError(f"Minari dataset {dataset_id!r}: not found under "
                           f"{minari_root(data_dir)} (local datasets: {listing})")
    return data


def _raw_metadata(dataset_id: str, data: Path) -> dict[str, Any]:
    try:
        meta = json.loads((data / "metadata.json").read_text())
    except (OSError, ValueError) as e:
        raise DatasetError(f"Minari dataset {dataset_id!r}: metadata.json: unreadable "
                           f"({e})") from None
    if not isinstance(meta, dict):
        raise DatasetError(f"Minari dataset {dataset_id!r}: metadata.json: expected an "
                           "object")
    return meta


def _env_spec_id(meta: dict[str, Any]) -> str | None:
    spec = meta.get("env_spec")
    if spec is None:
        return None
    try:
        return json.loads(spec).get("id") if isinstance(spec, str) else spec.get("id")
    except (ValueError, AttributeError):
        return None


def _task_spaces(task: Any) -> tuple[gym.Space | None, gym.Space | None]:
    """The task's observation and action spaces: a Gymnasium task's own; a JAX task's
    from its spec (a flat observation of `obs_dim`, a Box action of the spec's bounds)."""
    obs_space = getattr(task, "observation_space", None)
    act_space = getattr(task, "action_space", None)
    if obs_space is not None and act_space is not None:
        return obs_space, act_space
    spec = task.spec
    act = spec.action
    return None, gym.spaces.Box(np.asarray(act.low, np.float32),
                                np.asarray(act.high, np.float32), (act.dim,), np.float32)


def _task_env_ids(task: Any) -> set[str]:
    ids = {task.spec.id}
    for name in ("env_id", "gymnasium_id"):
        value = getattr(task, name, None)
        if isinstance(value, str):
            ids.add(value)
    return ids


def _same_box(a: gym.Space, b: gym.Space) -> bool:
    return (isinstance(a, gym.spaces.Box) and isinstance(b, gym.spaces.Box)
            and a.shape == b.shape and np.allclose(a.low, b.low) and np.allclose(a.high, b.high))


def _open_checked(dataset_id: str, task: Any, data_dir: str | os.PathLike | None):
    """(dataset, its data directory, its env id, the space to flatten with) after the
    metadata checks (spaces, env id, actions)."""
    from minari import MinariDataset

    data = _data_path(dataset_id, data_dir)
    meta = _raw_metadata(dataset_id, data)
    where = f"Minari dataset {dataset_id!r}"
    if "action_space" not in meta:
        raise DatasetError(f"{where}: action_space: missing (a dataset without actions "
                           "cannot serve as demonstrations or exploration)")
    env_id = _env_spec_id(meta)
    accepted = _task_env_ids(task)
    if env_id is not None and env_id not in accepted:
        raise DatasetError(f"{where}: env_spec.id: {env_id!r}, expected the task's id "
                           f"{task.spec.id!r}")
    try:
        dataset = MinariDataset(data)
    except (ValueError, AssertionError, KeyError, OSError) as e:
        raise DatasetError(f"{where}: unreadable ({type(e).__name__}: {e})") from None
    obs_space, act_space = _task_spaces(task)
    if obs_space is not None:
        if dataset.observation_space != obs_space:
            raise DatasetError(f"{where}: observation_space: {dataset.observation_space}, "
                               f"expected the task's {obs_space}")
    elif gym.spaces.flatdim(dataset.observation_space) != task.spec.obs_dim:
        raise DatasetError(f"{where}: observation_space: {dataset.observation_space} "
                           f"flattens to {gym.spaces.flatdim(dataset.observation_space)}, "
                           f"expected the task's width {task.spec.obs_dim}")
    same_action = (dataset.action_space == act_space if obs_space is not None
                   else _same_box(dataset.action_space, act_space))
    if not same_action:
        raise DatasetError(f"{where}: action_space: {dataset.action_space}, expected the "
                           f"task's {act_space}")
    # flattened in the task's own key order (Dict spaces compare equal in any order)
    return dataset, data, env_id, (obs_space if obs_space is not None
                                   else dataset.observation_space)


def check_minari_dataset(dataset_id: str, task: Any,
                         data_dir: str | os.PathLike | None = None) -> None:
    """The checks of `load_minari_transitions` that need no episode (the dataset exists,
    has actions, its spaces and env id are the task's), for refusing before anything
    runs; DatasetError naming the dataset and the field."""
    _open_checked(dataset_id, task, data_dir)


def _actions_of(episode: Any, space: gym.Space, n: int) -> np.ndarray | None:
    if episode.actions is None:
        return None
    try:
        a = np.asarray(episode.actions, dtype=np.float32)
    except (TypeError, ValueError):
        return None
    if a.shape[:1] != (n,):
        return None
    return a.reshape(n, -1)


def load_minari_transitions(
    dataset_id: str,
    task: Any,
    *,
    source: Literal["demos", "exploration"],
    data_dir: str | os.PathLike | None = None,
) -> tuple[Transition, dict[str, Any]]:
    """A local Minari dataset's episodes as one Transition batch (in order) and its info
    (dataset_id, path, env_id, source, episodes, steps).

    `task` is a `GymnasiumTask` (its spaces must equal the dataset's) or a task with a
    `spec` (the flattened width and the Box action bounds must match). `source` is
    'demos' (flag SOURCE_DEMO) or 'exploration' (SOURCE_SELF)."""
    if source not in MINARI_SOURCES:
        raise DatasetError(f"Minari dataset {dataset_id!r}: source: {source!r}, expected "
                           f"one of {', '.join(MINARI_SOURCES)}")
    dataset, data, env_id, obs_space = _open_checked(dataset_id, task, data_dir)
    where = f"Minari dataset {dataset_id!r}"
    parts: list[Transition] = []
    flag = MINARI_SOURCES[source]
    for episode in dataset.iterate_episodes():
        n = len(episode.rewards)
        ep = f"episode {episode.id}"
        actions = _actions_of(episode, dataset.action_space, n)
        if actions is None:
            raise DatasetError(f"{where}: {ep}: actions: missing, expected {n} actions")
        try:
            obs = flatten_obs_batch(obs_space, episode.observations, n + 1)
        except (ValueError, TypeError, IndexError) as e:
            raise DatasetError(f"{where}: {ep}: observations: expected {n + 1} "
                               f"observations of {obs_space} ({e})") from None
        rewards = np.asarray(episode.rewards, dtype=np.float64)
        terminated = np.asarray(episode.terminations, dtype=bool).reshape(-1)
        truncated = np.asarray(episode.truncations, dtype=bool).reshape(-1)
        if terminated.shape != (n,) or truncated.shape != (n,):
            raise DatasetError(f"{where}: {ep}: terminations/truncations: expected {n} "
                               "flags each")
        for field, values in (("observations", obs), ("actions", actions),
                              ("rewards", rewards)):
            if not np.all(np.isfinite(values)):
                raise DatasetError(f"{where}: {ep}: {field}: non-finite values (the first "
                                   "such episode); expected finite numbers")
        parts.append(Transition(
            obs=obs[:-1], action=actions, reward=rewards.astype(np.float32),
            next_obs=obs[1:], terminated=terminated, truncated=truncated,
            source=np.full(n, flag, np.int8)))
    if parts:
        transitions = Transition.concatenate(parts).to_numpy()
    else:
        dim = gym.spaces.flatdim(obs_space)
        act_dim = gym.spaces.flatdim(dataset.action_space)
        transitions = Transition(np.zeros((0, dim), np.float32),
                                 np.zeros((0, act_dim), np.float32), np.zeros(0, np.float32),
                                 np.zeros((0, dim), np.float32), np.zeros(0, bool),
                                 np.zeros(0, bool), np.zeros(0, np.int8))
    info = {"dataset_id": dataset_id, "path": str(data.parent), "env_id": env_id,
            "source": source, "episodes": len(parts), "steps": transitions.size}
    return transitions, info


def describe(
    dataset_id: str,
    *,
    data_dir: str | os.PathLike | None = None,
    success: SuccessRule | None = None,
) -> dict[str, Any]:
    """A dataset for reports: {dataset_id, env_id, episodes, steps, mean_return,
    success_rate, success_rule}. Success is decided by `success` (default: info
    'success'); success_rate is None when the rule is an info key no episode records."""
    from minari import MinariDataset

    data = _data_path(dataset_id, data_dir)
    meta = _raw_metadata(dataset_id, data)
    try:
        dataset = MinariDataset(data)
    except (ValueError, AssertionError, KeyError, OSError) as e:
        raise DatasetError(f"Minari dataset {dataset_id!r}: unreadable "
                           f"({type(e).__name__}: {e})") from None
    rule = success if success is not None else SuccessRule("info", key="success")
    returns, wins = [], []
    key_seen = False
    steps = 0
    for episode in dataset.iterate_episodes():
        ret = float(np.sum(np.asarray(episode.rewards, dtype=np.float64)))
        returns.append(ret)
        steps += len(episode.rewards)
        infos = episode.infos or {}
        hit = False
        if rule.kind == "info" and rule.key in infos:
            key_seen = True
            # infos[key][0] is the reset's info; the steps' follow
            hit = bool(np.any(np.asarray(infos[rule.key])[1:]))
        terminated = bool(np.any(np.asarray(episode.terminations, dtype=bool)))
        wins.append(rule.decide(terminated, ret, hit))
    rate = None
    if wins and (rule.kind != "info" or key_seen):
        rate = float(np.mean(wins))
    return {"dataset_id": dataset_id, "env_id": _env_spec_id(meta),
            "episodes": len(returns), "steps": steps,
            "mean_return": float(np.mean(returns)) if returns else None,
            "success_rate": rate, "success_rule": rule.describe()}
