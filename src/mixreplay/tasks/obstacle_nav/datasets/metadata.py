"""Dataset metadata and validation: the source, the environment parameters, Minari's
metadata file, episode arrays and action ranges checked with the field's name."""

from __future__ import annotations

import os
import stat
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from mixreplay.data.datasets.paths import META_KEY, DatasetError
from mixreplay.data.transition import SOURCE_DEMO, SOURCE_SELF
from mixreplay.env.core import ACTION_DIM, EnvParams
from mixreplay.env.registration import ENV_ID, register_envs
from mixreplay.fileio import read_json, write_json

SOURCES = ("human", "scripted", "self-exploration", "mixed")
"""Allowed values of a dataset's `source`."""
SOURCE_FLAGS = {"human": SOURCE_DEMO, "scripted": SOURCE_DEMO, "self-exploration": SOURCE_SELF}
"""The Transition.source flag of every transition of a single-source dataset."""
DATA_FORMATS = ("arrow", "hdf5")
"""Minari storage formats we write and read."""
HDF5_DIGEST_KEY = "hdf5_sha256"
"""Key of our metadata: the sha256 (hex) of an hdf5 dataset's main_data.hdf5."""
_RESERVED = {"source", "operators", "env_params", "package_version", "created", "updated",
             "episodes_written", "next_layout_index", HDF5_DIGEST_KEY}


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _write_json(path: Path, obj: Any, *, durable: bool) -> int:
    """Write a Minari metadata file atomically (Minari's layout); returns its size."""
    return write_json(path, obj, indent=1, sort_keys=False, trailing_newline=False,
                      durable=durable)


def _require_regular(path: Path, what: str) -> None:
    """Refuse a path that is not a regular file: opening a FIFO (or a device) for
    reading would block or read forever."""
    try:
        mode = os.stat(path).st_mode
    except FileNotFoundError:
        raise DatasetError(f"{path}: {what}: file is missing") from None
    except OSError as e:
        raise DatasetError(f"{path}: {what}: cannot read ({e.strerror})") from None
    if not stat.S_ISREG(mode):
        kind = ("a FIFO" if stat.S_ISFIFO(mode) else "a directory" if stat.S_ISDIR(mode)
                else "a socket" if stat.S_ISSOCK(mode) else "a device" if
                stat.S_ISCHR(mode) or stat.S_ISBLK(mode) else "not a plain file")
        raise DatasetError(f"{path}: {what}: is {kind}, expected a regular file")


def _read_json(path: Path, what: str) -> dict[str, Any]:
    obj = read_json(path, what, error=DatasetError)
    if not isinstance(obj, dict):
        raise DatasetError(f"{path}: {what}: expected a JSON object")
    return obj


def _spaces(params: EnvParams) -> tuple[gym.spaces.Box, gym.spaces.Box]:
    obs_space = gym.spaces.Box(-np.inf, np.inf, (params.obs_dim,), np.float32)
    action_space = gym.spaces.Box(0.0, 1.0, (ACTION_DIM,), np.float32)
    return obs_space, action_space


def _env_spec_json(params: EnvParams) -> str | None:
    register_envs()
    spec = gym.spec(ENV_ID)
    # The env takes every EnvParams field as a keyword, so recover_environment() rebuilds
    # the exact parameters the data was collected with.
    # dataclasses.replace: EnvSpec's namespace/name/version are not __init__ arguments.
    import dataclasses

    spec = dataclasses.replace(spec, kwargs={**spec.kwargs, **params.to_dict()})
    try:
        return spec.to_json()
    except (TypeError, ValueError):
        return None


def _check_source(source: str) -> str:
    if source not in SOURCES:
        raise DatasetError(f"source: {source!r} is not one of {', '.join(SOURCES)}")
    return source


def _params_from(meta: dict[str, Any], path: Path) -> EnvParams:
    raw = meta.get("env_params")
    if not isinstance(raw, dict):
        raise DatasetError(f"{path}: {META_KEY}.env_params: missing or not an object")
    defaults = EnvParams().to_dict()
    wrong = []
    for key, value in raw.items():
        if key not in defaults:
            continue  # from_dict names unknown keys
        want = type(defaults[key])
        ok = (isinstance(value, int) if want is int else isinstance(value, int | float))
        if isinstance(value, bool) or not ok:
            wrong.append(f"{key}={value!r} (expected {'an integer' if want is int else 'a number'}"
                         f", e.g. {defaults[key]!r})")
    if wrong:
        raise DatasetError(
            f"{path}: {META_KEY}.env_params: wrong type for {len(wrong)} field(s): "
            + ", ".join(wrong)
        )
    try:
        return EnvParams.from_dict(raw)
    except (TypeError, ValueError) as e:
        raise DatasetError(f"{path}: {META_KEY}.env_params: {e}") from None


def _params_diff(a: EnvParams, b: EnvParams) -> list[str]:
    da, db = a.to_dict(), b.to_dict()
    return [f"{k}={da[k]!r} (expected {db[k]!r})" for k in da if da[k] != db[k]]


def _new_minari_metadata(
    dataset_id: str, source: str, params: EnvParams, data_format: str, extra: dict[str, Any]
) -> dict[str, Any]:
    import minari
    from minari.serialization import serialize_space

    import mixreplay

    obs_space, action_space = _spaces(params)
    operator = extra.get("operator")
    now = time.strftime("%Y-%m-%dT%H:%M:%S%z")
    ours = {
        "source": source,
        **extra,
        "operators": [operator] if operator else [],
        "env_params": params.to_dict(),
        "package_version": mixreplay.__version__,
        "created": now,
        "updated": now,
        "episodes_written": 0,
        "next_layout_index": 0,
    }
    meta: dict[str, Any] = {
        "dataset_id": dataset_id,
        "total_episodes": 0,
        "total_steps": 0,
        "data_format": data_format,
        "jpeg_encoding": False,
        "observation_space": serialize_space(obs_space),
        "action_space": serialize_space(action_space),
        "minari_version": minari.__version__,
        "algorithm_name": {"human": "keyboard (mixreplay record)",
                           "scripted": "scripted demonstrator (mixreplay demos)",
                           "self-exploration": "DDPG self-exploration",
                           "mixed": "mixed replay buffer"}[source],
        "description": f"ObstacleNav transitions, source: {source}",
        "dataset_size": 0.0,
        META_KEY: ours,
    }
    spec = _env_spec_json(params)
    if spec is not None:
        meta["env_spec"] = spec
    if operator:
        meta["author"] = [operator]
    return meta


def _check_episode_arrays(
    obs: Any, actions: Any, rewards: Any, terms: Any, truncs: Any, obs_dim: int, where: str
) -> tuple[np.ndarray, ...]:
    obs = np.asarray(obs, dtype=np.float32)
    actions = np.asarray(actions, dtype=np.float32)
    rewards = np.asarray(rewards, dtype=np.float32)
    terms = np.asarray(terms)
    truncs = np.asarray(truncs)
    steps = rewards.shape[0] if rewards.ndim == 1 else -1
    expected = {
        "observations": (obs, (steps + 1, obs_dim)),
        "actions": (actions, (steps, ACTION_DIM)),
        "rewards": (rewards, (steps,)),
        "terminations": (terms, (steps,)),
        "truncations": (truncs, (steps,)),
    }
    if steps < 1:
        raise DatasetError(
            f"{where}: rewards: expected shape (T,) with T >= 1, got {rewards.shape}"
        )
    for name, (arr, shape) in expected.items():
        if arr.shape != shape:
            raise DatasetError(f"{where}: {name}: expected shape {shape}, got {arr.shape}")
        if arr.dtype.kind == "f" and not np.all(np.isfinite(arr)):
            raise DatasetError(f"{where}: {name}: contains NaN or infinite values")
    _check_action_range(actions, where, "actions")
    return obs, actions, rewards, terms.astype(bool), truncs.astype(bool)


def _check_action_range(actions: np.ndarray, where: str, name: str) -> None:
    """Every action component in [0, 1] (key presses or softmax probabilities)."""
    bad = np.flatnonzero(np.any((actions < 0.0) | (actions > 1.0), axis=1))
    if len(bad):
        row = ", ".join(f"{v:g}" for v in actions[bad[0]])
        raise DatasetError(
            f"{where}: {name}: step {int(bad[0])} holds [{row}], outside [0, 1]^"
            f"{ACTION_DIM} ({len(bad)} such step(s); actions are key presses or "
            "probabilities in [0, 1])"
        )
