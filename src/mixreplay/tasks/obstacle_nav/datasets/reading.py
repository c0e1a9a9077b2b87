"""Reading datasets: `dataset_metadata` and `load_transitions` (validated, collection order)."""

from __future__ import annotations

import hashlib
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from mixreplay.data.datasets.paths import HDF5_FILE, METADATA_FILE, DatasetError, dataset_path
from mixreplay.data.transition import Transition
from mixreplay.env.core import EnvParams
from mixreplay.tasks.obstacle_nav.datasets.arrow import DIGEST_KEY, _read_arrow_episode
from mixreplay.tasks.obstacle_nav.datasets.hdf5 import _read_hdf5_episodes
from mixreplay.tasks.obstacle_nav.datasets.metadata import (
    DATA_FORMATS,
    HDF5_DIGEST_KEY,
    META_KEY,
    SOURCE_FLAGS,
    SOURCES,
    _check_episode_arrays,
    _params_diff,
    _params_from,
    _read_json,
)


def _read_dataset_meta(
    dataset_id: str, data_dir: Any
) -> tuple[Path, dict[str, Any], dict[str, Any]]:
    root = dataset_path(dataset_id, data_dir)
    data = root / "data"
    if not data.is_dir():
        raise DatasetError(f"{data}: dataset {dataset_id!r} not found")
    meta_file = data / METADATA_FILE
    meta = _read_json(meta_file, "metadata")
    ours = meta.get(META_KEY)
    if not isinstance(ours, dict):
        raise DatasetError(f"{meta_file}: {META_KEY}: missing (not a mixreplay dataset)")
    src = ours.get("source")
    if src not in SOURCES:
        raise DatasetError(
            f"{meta_file}: {META_KEY}.source: {src!r} is not one of {', '.join(SOURCES)}"
        )
    for key in ("total_episodes", "total_steps"):
        if not isinstance(meta.get(key), int) or meta[key] < 0:
            raise DatasetError(f"{meta_file}: {key}: expected a non-negative integer")
    if meta.get("data_format") not in DATA_FORMATS:
        raise DatasetError(
            f"{meta_file}: data_format: {meta.get('data_format')!r} is not one of "
            f"{', '.join(DATA_FORMATS)}"
        )
    return data, meta, ours


def dataset_metadata(dataset_id: str, data_dir: str | os.PathLike | None = None) -> dict[str, Any]:
    """Our metadata fields plus dataset_id, total_episodes, total_steps, data_format, path."""
    data, meta, ours = _read_dataset_meta(dataset_id, data_dir)
    return {
        **ours,
        "dataset_id": meta.get("dataset_id", dataset_id),
        "total_episodes": meta["total_episodes"],
        "total_steps": meta["total_steps"],
        "data_format": meta["data_format"],
        "path": str(data.parent),
    }


def load_transitions(
    dataset_id: str,
    *,
    data_dir: str | os.PathLike | None = None,
    env_params: EnvParams | None = EnvParams(),  # noqa: B008 (immutable)
    allow_other_params: bool = False,
) -> tuple[Transition, dict[str, Any]]:
    """Load and validate a dataset as one Transition batch (collection order) + its metadata.

    The source flag is SOURCE_DEMO for human/scripted data, SOURCE_SELF for
    self-exploration, per step for mixed data. A dataset made with parameters other than
    `env_params` is refused unless `allow_other_params` (None skips the check). The
    metadata has an `episodes` list (each episode's stored info).

    Every file read is checked against the sha256 its dataset recorded when it was
    written (each arrow episode's, the hdf5 file's): a file changed since is refused,
    naming it. Datasets written before the digests were recorded load unchecked.
    """
    data, meta, ours = _read_dataset_meta(dataset_id, data_dir)
    meta_file = data / METADATA_FILE
    stored = _params_from(ours, meta_file)
    if env_params is not None and stored != env_params and not allow_other_params:
        raise DatasetError(
            f"{meta_file}: {META_KEY}.env_params: dataset made with other environment "
            "parameters (pass allow_other_params=True to accept): "
            + ", ".join(_params_diff(stored, env_params))
        )
    obs_dim = stored.obs_dim
    source = ours["source"]
    total = meta["total_episodes"]
    if total == 0:
        raise DatasetError(f"{meta_file}: total_episodes: dataset has no episodes")
    if meta["data_format"] == "arrow":
        def episodes():
            for i in range(total):
                ep_dir = data / str(i)
                ep = _read_arrow_episode(ep_dir, obs_dim)
                ep["meta"] = _read_json(ep_dir / METADATA_FILE, "episode metadata")
                ep["meta_digest"] = ep["meta"].get(DIGEST_KEY)
                yield ep
        eps: Iterator[dict[str, Any]] = episodes()
    else:
        eps = _read_hdf5_episodes(data / HDF5_FILE, total, obs_dim)
    parts: dict[str, list[np.ndarray]] = {k: [] for k in Transition._fields}
    infos = []
    for i, ep in enumerate(eps):
        where = f"{ep['file']} (episode {i})"
        o, a, r, te, tu = _check_episode_arrays(
            ep["observations"], ep["actions"], ep["rewards"], ep["terminations"],
            ep["truncations"], obs_dim, where,
        )
        n = r.shape[0]
        if source == "mixed":
            src = ep.get("source")
            if src is None or src.shape != (n,) or not np.all(np.isin(src, (0, 1))):
                raise DatasetError(
                    f"{where}: infos/source: per-step source flags missing or invalid"
                )
            src = src.astype(np.int8)
        else:
            src = np.full(n, SOURCE_FLAGS[source], np.int8)
        if meta["data_format"] == "arrow":
            ep["meta"] = {k: v for k, v in ep["meta"].items() if k != DIGEST_KEY}
            _check_digest(ep["file"], ep.get("sha256"), ep["meta_digest"],
                          ep["file"].parent / METADATA_FILE)
        parts["obs"].append(o[:-1])
        parts["next_obs"].append(o[1:])
        parts["action"].append(a)
        parts["reward"].append(r)
        parts["terminated"].append(te)
        parts["truncated"].append(tu)
        parts["source"].append(src)
        infos.append(ep["meta"])
    if meta["data_format"] == "hdf5" and ours.get(HDF5_DIGEST_KEY) is not None:
        file = data / HDF5_FILE
        _check_digest(file, hashlib.sha256(file.read_bytes()).hexdigest(),
                      ours[HDF5_DIGEST_KEY], meta_file)
    tr = Transition(*(np.concatenate(parts[k]) for k in Transition._fields)).to_numpy()
    if tr.size != meta["total_steps"]:
        raise DatasetError(
            f"{meta_file}: total_steps: says {meta['total_steps']}, episodes hold {tr.size}"
        )
    out = dataset_metadata(dataset_id, data_dir)
    out["episodes"] = infos
    return tr, out


def _check_digest(file: Path, actual: str | None, recorded: Any, where: Path) -> None:
    """Refuse `file` if the sha256 of its bytes is not the one recorded in `where`."""
    if recorded is None or actual is None:
        return  # written before digests were recorded (or not by mixreplay)
    if actual != recorded:
        raise DatasetError(
            f"{file}: (whole file): its content differs from the sha256 recorded in {where} "
            "when it was written (changed or corrupted since); restore the file or "
            "record the data again")
