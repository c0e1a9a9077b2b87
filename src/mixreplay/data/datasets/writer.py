"""Minari datasets of ObstacleNav transitions: writing, appending episode by episode, loading.

A dataset `ID` lives in `DATA_DIR/ID/data/` in Minari's layout, so `minari.load_dataset(ID)`
opens it when `MINARI_DATASETS_PATH=DATA_DIR`. We write Minari's `arrow` format: one
directory per episode (`data/<i>/part-0.arrow` + `data/<i>/metadata.json`), which makes
appending safe. An episode is written into a hidden staging directory and moved into
place with one `rename`, then the dataset's `metadata.json` (which holds the episode
count Minari reads) is replaced atomically; so a kill at any instant leaves every
earlier episode readable, and at worst one finished-but-uncounted episode directory,
which the next `EpisodeWriter` adopts. `write_transitions` builds a whole dataset in a
hidden directory and renames it into place. Minari's `hdf5` format is also written (on
request) and read.

Our own fields sit under the `"mixreplay"` key of `metadata.json`: source, operator(s),
the full environment parameters, the package version and whatever the caller adds
(demonstrator settings, agent hash). Nothing is ever unpickled.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import shutil
import stat
import time
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from mixreplay.data.transition import SOURCE_DEMO, SOURCE_SELF, Transition
from mixreplay.env.core import ACTION_DIM, EnvParams
from mixreplay.env.registration import ENV_ID, register_envs
from mixreplay.errors import MixreplayError
from mixreplay.fileio import hold_lock, json_bytes, read_json, to_json_safe, write_json

SOURCES = ("human", "scripted", "self-exploration", "mixed")
"""Allowed values of a dataset's `source`."""
SOURCE_FLAGS = {"human": SOURCE_DEMO, "scripted": SOURCE_DEMO, "self-exploration": SOURCE_SELF}
"""The Transition.source flag of every transition of a single-source dataset."""
DATA_FORMATS = ("arrow", "hdf5")
"""Minari storage formats we write and read."""
META_KEY = "mixreplay"
METADATA_FILE = "metadata.json"
EPISODE_FILE = "part-0.arrow"
HDF5_FILE = "main_data.hdf5"
_RESERVED = {"source", "operators", "env_params", "package_version", "created", "updated",
             "episodes_written", "next_layout_index"}


class DatasetError(MixreplayError, ValueError):
    """A dataset is missing, malformed or incompatible; the message names the file and field."""


# ----------------------------------------------------------------------------- paths


def default_data_dir() -> Path:
    """`$MIXREPLAY_DATA_DIR`, or `./data`."""
    return Path(os.environ.get("MIXREPLAY_DATA_DIR") or "data")


def check_dataset_id(dataset_id: str) -> str:
    """Refuse ids Minari cannot load: they must look like `[namespace/]name-vN`."""
    from minari.dataset.minari_dataset import parse_dataset_id

    try:
        parse_dataset_id(dataset_id)
    except (ValueError, TypeError):
        raise DatasetError(
            f"dataset id {dataset_id!r}: must look like [namespace/]name-vN "
            "(letters, digits, '-', '_'; e.g. mixreplay/human-alice-v0)"
        ) from None
    return dataset_id


def dataset_path(dataset_id: str, data_dir: str | os.PathLike | None = None) -> Path:
    """The directory of dataset `dataset_id` (Minari's `MINARI_DATASETS_PATH/ID`)."""
    check_dataset_id(dataset_id)
    root = Path(data_dir) if data_dir is not None else default_data_dir()
    return root / dataset_id


# ----------------------------------------------------------------------------- helpers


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


# ----------------------------------------------------------------------------- arrow I/O


def _fixed_list(values: np.ndarray):
    import pyarrow as pa

    values = np.ascontiguousarray(values)
    return pa.FixedSizeListArray.from_arrays(
        pa.array(values.reshape(-1)), list_size=values.shape[1]
    )


def _write_arrow_episode(
    ep_dir: Path,
    obs: np.ndarray,
    actions: np.ndarray,
    rewards: np.ndarray,
    terms: np.ndarray,
    truncs: np.ndarray,
    source_steps: np.ndarray | None,
    ep_meta: dict[str, Any],
    *,
    durable: bool,
) -> int:
    """One episode in Minari's arrow layout (per-step columns padded to T+1 rows)."""
    import pyarrow as pa
    import pyarrow.ipc as ipc

    def padded(x: np.ndarray) -> np.ndarray:  # one zero row more, as Minari stores them
        out = np.zeros((x.shape[0] + 1, *x.shape[1:]), x.dtype)
        out[:-1] = x
        return out

    columns = {
        "observations": _fixed_list(obs),
        "actions": _fixed_list(padded(actions)),
        "rewards": pa.array(padded(rewards)),
        "terminations": pa.array(padded(terms)),
        "truncations": pa.array(padded(truncs)),
    }
    if source_steps is not None:
        src = np.asarray(source_steps, dtype=np.int8)
        src = np.concatenate([src, src[-1:]])
        columns["infos"] = pa.StructArray.from_arrays([pa.array(src)], names=["source"])
    batch = pa.RecordBatch.from_pydict(columns)
    ep_dir.mkdir()
    file = ep_dir / EPISODE_FILE
    try:
        with open(file, "wb") as fh:
            with ipc.new_file(fh, batch.schema) as writer:
                writer.write_batch(batch)
            if durable:
                fh.flush()
                os.fsync(fh.fileno())
    except OSError as e:  # a full disk or a file-size limit: the error names no file
        if e.filename is not None:
            raise
        raise OSError(e.errno, e.strerror, str(file)) from e
    size = file.stat().st_size
    size += _write_json(ep_dir / METADATA_FILE, ep_meta, durable=durable)
    if durable:
        _fsync_dir(ep_dir)
    return size


def _column(table: Any, name: str, file: Path, *, required: bool = True) -> Any:
    if name not in table.column_names:
        if not required:
            return None
        raise DatasetError(f"{file}: {name}: column is missing")
    return table.column(name).combine_chunks()


def _fixed_list_to_numpy(col: Any, name: str, width: int, file: Path) -> np.ndarray:
    import pyarrow as pa

    if not pa.types.is_fixed_size_list(col.type):
        raise DatasetError(f"{file}: {name}: expected fixed-size float lists, got {col.type}")
    if col.type.list_size != width:
        raise DatasetError(
            f"{file}: {name}: width {col.type.list_size}, expected {width} "
            "(set by the dataset's env_params)"
        )
    if not pa.types.is_floating(col.type.value_type):
        raise DatasetError(f"{file}: {name}: dtype {col.type.value_type}, expected float32")
    return col.flatten().to_numpy(zero_copy_only=False).reshape(-1, width)


def _plain_to_numpy(col: Any, name: str, kind: str, file: Path) -> np.ndarray:
    arr = col.to_numpy(zero_copy_only=False)
    if kind == "f" and arr.dtype.kind != "f":
        raise DatasetError(f"{file}: {name}: dtype {arr.dtype}, expected a float type")
    if kind == "b" and arr.dtype.kind != "b":
        raise DatasetError(f"{file}: {name}: dtype {arr.dtype}, expected bool")
    return arr


def _read_arrow_episode(ep_dir: Path, obs_dim: int) -> dict[str, np.ndarray]:
    import pyarrow as pa
    import pyarrow.ipc as ipc

    if (ep_dir / EPISODE_FILE).is_file():
        files = [ep_dir / EPISODE_FILE]
    else:
        files = sorted(ep_dir.glob("*.arrow")) if ep_dir.is_dir() else []
    if not files:
        raise DatasetError(f"{ep_dir}: observations: episode directory has no .arrow file")
    tables = []
    for file in files:
        _require_regular(file, "(whole file)")
        try:
            with pa.OSFile(str(file), "rb") as src:  # read, not mmap: the arrays outlive it
                tables.append(ipc.open_file(src).read_all())
        except (pa.ArrowException, OSError) as e:
            raise DatasetError(
                f"{file}: (whole file): not a readable Arrow file, truncated or corrupt ({e})"
            ) from None
    table = pa.concat_tables(tables) if len(tables) > 1 else tables[0]
    file = files[0]
    out = {
        "observations": _fixed_list_to_numpy(
            _column(table, "observations", file), "observations", obs_dim, file
        ),
        "actions": _fixed_list_to_numpy(
            _column(table, "actions", file), "actions", ACTION_DIM, file
        )[:-1],
        "rewards": _plain_to_numpy(_column(table, "rewards", file), "rewards", "f", file)[:-1],
        "terminations": _plain_to_numpy(
            _column(table, "terminations", file), "terminations", "b", file
        )[:-1],
        "truncations": _plain_to_numpy(
            _column(table, "truncations", file), "truncations", "b", file
        )[:-1],
        "file": file,
    }
    infos = _column(table, "infos", file, required=False)
    if infos is not None and "source" in [f.name for f in infos.type]:
        out["source"] = infos.field("source").to_numpy(zero_copy_only=False)[:-1]
    return out


# ----------------------------------------------------------------------------- hdf5 I/O


def _write_hdf5(file: Path, episodes: Iterator[tuple], *, mixed: bool) -> int:
    """Minari's hdf5 layout: one group `episode_<i>` per episode."""
    import h5py

    total = 0
    with h5py.File(file, "w", track_order=True) as f:
        for i, (obs, actions, rewards, terms, truncs, src, ep_meta) in enumerate(episodes):
            g = f.create_group(f"episode_{i}")
            for k, v in ep_meta.items():
                g.attrs[k] = v
            g["observations"] = obs
            g["actions"] = actions
            g["rewards"] = rewards
            g["terminations"] = terms
            g["truncations"] = truncs
            infos = g.create_group("infos")  # Minari expects the group, even empty
            if mixed:
                infos["source"] = np.concatenate([src, src[-1:]]).astype(np.int8)
            total += 1
    return total


def _read_hdf5_episodes(file: Path, total: int, obs_dim: int) -> Iterator[dict[str, Any]]:
    import h5py

    _require_regular(file, "(whole file)")
    try:
        f = h5py.File(file, "r")
    except (OSError, ValueError) as e:
        raise DatasetError(
            f"{file}: (whole file): not a readable HDF5 file, truncated or corrupt ({e})"
        ) from None
    with f:
        for i in range(total):
            name = f"episode_{i}"
            try:
                g = f[name]
            except (KeyError, OSError, ValueError) as e:
                raise DatasetError(f"{file}: {name}: episode group unreadable ({e})") from None
            ep: dict[str, Any] = {"file": file, "meta": {k: _attr(v) for k, v in g.attrs.items()}}
            for key, kind in (("observations", "f"), ("actions", "f"), ("rewards", "f"),
                              ("terminations", "b"), ("truncations", "b")):
                try:
                    arr = np.asarray(g[key][()])
                except (KeyError, OSError, ValueError) as e:
                    raise DatasetError(f"{file}: {name}/{key}: unreadable ({e})") from None
                if arr.dtype.kind != kind:
                    raise DatasetError(
                        f"{file}: {name}/{key}: dtype {arr.dtype}, expected "
                        + ("a float type" if kind == "f" else "bool")
                    )
                ep[key] = arr
            obs = ep["observations"]
            if obs.ndim != 2 or obs.shape[1] != obs_dim:
                raise DatasetError(
                    f"{file}: {name}/observations: shape {obs.shape}, expected (T+1, {obs_dim}) "
                    "(width set by the dataset's env_params)"
                )
            if "infos" in g and "source" in g["infos"]:
                ep["source"] = np.asarray(g["infos"]["source"][()])[:-1]
            yield ep


def _attr(v: Any) -> Any:
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, bytes):
        return v.decode()
    return v


# ----------------------------------------------------------------------------- writing


def _split_episodes(tr: Transition) -> tuple[np.ndarray, np.ndarray]:
    """(starts, ends) of the episodes in collection order, ends inclusive.

    An episode ends where terminated | truncated, where the next transition does not
    continue from this one's next_obs (so a shuffled buffer still round-trips), and at
    the last transition (an unfinished episode is kept).
    """
    n = tr.size
    done = tr.terminated | tr.truncated
    breaks = done.copy()
    if n > 1:
        breaks[:-1] |= np.any(tr.next_obs[:-1] != tr.obs[1:], axis=1)
        breaks[:-1] |= tr.source[:-1] != tr.source[1:]
    breaks[-1] = True
    ends = np.flatnonzero(breaks)
    starts = np.concatenate([[0], ends[:-1] + 1])
    return starts, ends


def _validate_transitions(tr: Transition, params: EnvParams, where: str) -> Transition:
    try:
        tr = Transition(*tr).to_numpy()
    except (TypeError, ValueError) as e:
        raise DatasetError(f"{where}: transitions: not convertible to arrays ({e})") from None
    n = tr.size
    if n < 1:
        raise DatasetError(f"{where}: transitions: empty")
    shapes = {
        "obs": (n, params.obs_dim),
        "action": (n, ACTION_DIM),
        "reward": (n,),
        "next_obs": (n, params.obs_dim),
        "terminated": (n,),
        "truncated": (n,),
        "source": (n,),
    }
    for name, shape in shapes.items():
        arr = getattr(tr, name)
        if arr.shape != shape:
            raise DatasetError(f"{where}: {name}: expected shape {shape}, got {arr.shape}")
        if arr.dtype.kind == "f" and not np.all(np.isfinite(arr)):
            raise DatasetError(f"{where}: {name}: contains NaN or infinite values")
    _check_action_range(tr.action, where, "action")
    if not np.all(np.isin(tr.source, (SOURCE_SELF, SOURCE_DEMO))):
        raise DatasetError(f"{where}: source: flags must be SOURCE_SELF (0) or SOURCE_DEMO (1)")
    return tr


def write_transitions(
    dataset_id: str,
    transitions: Transition,
    *,
    source: str,
    metadata: dict[str, Any] | None = None,
    env_params: EnvParams | None = None,
    data_dir: str | os.PathLike | None = None,
    overwrite: bool = False,
    data_format: str = "arrow",
) -> Path:
    """Write transitions (in collection order) as a new Minari dataset; returns its directory.

    Episodes are split where terminated | truncated; a final unfinished episode is kept.
    Atomic: the dataset appears complete or not at all. An existing dataset is refused
    unless `overwrite`. `source` is one of SOURCES; for single-source datasets every
    transition's source flag must match it.
    """
    _check_source(source)
    if data_format not in DATA_FORMATS:
        raise DatasetError(f"data_format: {data_format!r} is not one of {', '.join(DATA_FORMATS)}")
    params = env_params if env_params is not None else EnvParams()
    final = dataset_path(dataset_id, data_dir)
    extra = dict(metadata or {})
    bad = sorted(_RESERVED & set(extra))
    if bad:
        raise DatasetError(f"metadata: key {bad[0]!r} is reserved (set by the dataset layer)")
    if final.exists() and not overwrite:
        raise DatasetError(f"{final}: dataset already exists (pass overwrite=True to replace it)")
    tr = _validate_transitions(transitions, params, str(final))
    if source in SOURCE_FLAGS and np.any(tr.source != SOURCE_FLAGS[source]):
        raise DatasetError(
            f"{final}: source: transitions carry flags other than {SOURCE_FLAGS[source]} "
            f"but the dataset source is {source!r} (use 'mixed')"
        )
    final.parent.mkdir(parents=True, exist_ok=True)
    staging = final.parent / f".{final.name}.writing-{os.getpid()}-{uuid.uuid4().hex[:8]}"
    data = staging / "data"
    try:
        data.mkdir(parents=True)
        meta = _new_minari_metadata(dataset_id, source, params, data_format, extra)
        starts, ends = _split_episodes(tr)
        mixed = source == "mixed"

        def episodes():
            for i, (s, e) in enumerate(zip(starts, ends, strict=True)):
                obs = np.concatenate([tr.obs[s : e + 1], tr.next_obs[e : e + 1]])
                ep_meta = {"id": i, "total_steps": int(e - s + 1), "write_seq": i}
                yield (obs, tr.action[s : e + 1], tr.reward[s : e + 1], tr.terminated[s : e + 1],
                       tr.truncated[s : e + 1], tr.source[s : e + 1] if mixed else None, ep_meta)

        size = 0
        if data_format == "arrow":
            for i, (o, a, r, te, tu, src, em) in enumerate(episodes()):
                size += _write_arrow_episode(data / str(i), o, a, r, te, tu, src, em, durable=False)
        else:
            _write_hdf5(data / HDF5_FILE, episodes(), mixed=mixed)
            size = (data / HDF5_FILE).stat().st_size
        meta["total_episodes"] = len(starts)
        meta["total_steps"] = tr.size
        meta["dataset_size"] = round(size / 1e6, 1)
        meta[META_KEY]["episodes_written"] = len(starts)
        _write_json(data / METADATA_FILE, meta, durable=False)
        if final.exists():
            old = final.parent / f".{final.name}.old-{uuid.uuid4().hex[:8]}"
            os.rename(final, old)
            os.rename(staging, final)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.rename(staging, final)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    return final


class EpisodeWriter:
    """Appends finished episodes to an arrow dataset, each durable when `add_episode` returns.

    Creates the dataset if it does not exist, otherwise appends (refusing another source,
    other environment parameters or other fixed metadata). One writer per dataset at a
    time (a file lock). Use as a context manager or call `close()`.
    """

    def __init__(
        self,
        dataset_id: str,
        *,
        source: str,
        metadata: dict[str, Any] | None = None,
        env_params: EnvParams | None = None,
        data_dir: str | os.PathLike | None = None,
        durable: bool = True,
    ):
        _check_source(source)
        self._durable = durable
        self.dataset_id = dataset_id
        self.source = source
        self.params = env_params if env_params is not None else EnvParams()
        self.path = dataset_path(dataset_id, data_dir)
        self.data_dir = Path(data_dir) if data_dir is not None else default_data_dir()
        self._data = self.path / "data"
        self._meta_file = self._data / METADATA_FILE
        extra = dict(metadata or {})
        bad = sorted(_RESERVED & set(extra))
        if bad:
            raise DatasetError(f"metadata: key {bad[0]!r} is reserved (set by the dataset layer)")
        if not self.path.exists():
            self._create(extra)
        self._lock = hold_lock(self._data / ".lock",
                               f"{self.path}: dataset is being written by another process",
                               error=DatasetError)
        try:
            self._meta = _read_json(self._meta_file, "metadata")
            self._check_compatible(extra)
            self._recover()
        except BaseException:
            self.close()
            raise

    # -- set-up

    def _create(self, extra: dict[str, Any]) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        tag = f"{os.getpid()}-{uuid.uuid4().hex[:8]}"
        staging = self.path.parent / f".{self.path.name}.writing-{tag}"
        try:
            (staging / "data").mkdir(parents=True)
            meta = _new_minari_metadata(self.dataset_id, self.source, self.params, "arrow", extra)
            _write_json(staging / "data" / METADATA_FILE, meta, durable=True)
            _fsync_dir(staging / "data")
            try:
                os.rename(staging, self.path)
            except OSError:
                if not self.path.exists():
                    raise
                shutil.rmtree(staging, ignore_errors=True)  # created concurrently: append to it
            _fsync_dir(self.path.parent)
        except BaseException:
            shutil.rmtree(staging, ignore_errors=True)
            raise

    def _check_compatible(self, extra: dict[str, Any]) -> None:
        f = self._meta_file
        if self._meta.get("data_format") != "arrow":
            raise DatasetError(
                f"{f}: data_format: {self._meta.get('data_format')!r}; only arrow datasets "
                "can be appended to"
            )
        ours = self._meta.get(META_KEY)
        if not isinstance(ours, dict):
            raise DatasetError(f"{f}: {META_KEY}: missing (not a mixreplay dataset)")
        if ours.get("source") != self.source:
            raise DatasetError(
                f"{f}: {META_KEY}.source: dataset is {ours.get('source')!r}, cannot append "
                f"{self.source!r} episodes"
            )
        stored = _params_from(ours, f)
        if stored != self.params:
            raise DatasetError(
                f"{f}: {META_KEY}.env_params: dataset made with other environment parameters: "
                + ", ".join(_params_diff(stored, self.params))
            )
        for key, value in extra.items():
            if key == "operator":
                continue
            if key in ours and to_json_safe(value) != ours[key]:
                raise DatasetError(
                    f"{f}: {META_KEY}.{key}: dataset has {ours[key]!r}, this run has {value!r}"
                )
        operator = extra.get("operator")
        changed = False
        for key, value in extra.items():
            if key not in ours:
                ours[key] = value
                changed = True
        if operator and operator not in ours.setdefault("operators", []):
            ours["operators"].append(operator)
            self._meta["author"] = sorted(set(self._meta.get("author", [])) | {operator})
            changed = True
        if changed:
            self._save_meta()

    def _episode_dirs(self) -> list[int]:
        return sorted(int(p.name) for p in self._data.iterdir() if p.is_dir() and p.name.isdigit())

    def _recover(self) -> None:
        """Adopt an episode that was moved into place but not yet counted; drop leftovers."""
        for p in self._data.iterdir():
            if p.name.startswith((".staging-", ".trash-")):
                shutil.rmtree(p, ignore_errors=True)
        ours = self._meta[META_KEY]
        changed = False
        while (self._data / str(self.num_episodes)).is_dir():
            ep_dir = self._data / str(self.num_episodes)
            try:
                em = _read_json(ep_dir / METADATA_FILE, "episode metadata")
                _read_arrow_episode(ep_dir, self.params.obs_dim)
            except DatasetError:
                break
            if em.get("write_seq") != ours.get("episodes_written"):
                break  # a discarded episode whose removal was interrupted
            self._count(em)
            changed = True
        for i in self._episode_dirs():
            if i >= self.num_episodes:
                shutil.rmtree(self._data / str(i), ignore_errors=True)
        if changed:
            self._save_meta()

    # -- state

    @property
    def num_episodes(self) -> int:
        """Episodes in the dataset."""
        return int(self._meta["total_episodes"])

    @property
    def num_steps(self) -> int:
        """Transitions in the dataset."""
        return int(self._meta["total_steps"])

    @property
    def next_layout_index(self) -> int:
        """Index of the next layout in the seeded sequence (survives discards and restarts)."""
        return int(self._meta[META_KEY].get("next_layout_index", 0))

    @property
    def metadata(self) -> dict[str, Any]:
        """The dataset's mixreplay metadata (a copy)."""
        return json.loads(json.dumps(self._meta[META_KEY]))

    def _count(self, em: dict[str, Any]) -> None:
        ours = self._meta[META_KEY]
        self._meta["total_episodes"] = self.num_episodes + 1
        self._meta["total_steps"] = self.num_steps + int(em["total_steps"])
        ours["episodes_written"] = int(ours.get("episodes_written", 0)) + 1
        if "layout_index" in em:
            ours["next_layout_index"] = max(self.next_layout_index, int(em["layout_index"]) + 1)

    def _save_meta(self) -> None:
        self._meta[META_KEY]["updated"] = time.strftime("%Y-%m-%dT%H:%M:%S%z")
        _write_json(self._meta_file, self._meta, durable=self._durable)

    # -- writing

    def add_episode(
        self,
        obs: Any,
        actions: Any,
        rewards: Any,
        terminations: Any,
        truncations: Any,
        *,
        info: dict[str, Any],
    ) -> None:
        """Append one finished episode: obs (T+1, d), actions (T, 5), rewards/flags (T,).

        `info` (JSON-serialisable: operator, layout_seed, layout_index, success, steps...)
        becomes the episode's metadata. Durable on return.
        """
        self.add_episodes([(obs, actions, rewards, terminations, truncations, info)])

    def add_episodes(self, episodes: list[tuple]) -> None:
        """Append (obs, actions, rewards, terminations, truncations, info) episodes in order,
        then count them with one metadata update (a kill midway keeps a prefix)."""
        if self._lock.closed:
            raise DatasetError(f"{self.path}: writer is closed")
        ours = self._meta[META_KEY]
        prepared = []
        for k, (obs, actions, rewards, terms, truncs, info) in enumerate(episodes):
            where = f"{self.path} (new episode {self.num_episodes + k})"
            arrays = _check_episode_arrays(
                obs, actions, rewards, terms, truncs, self.params.obs_dim, where
            )
            ep_meta = {**info, "id": self.num_episodes + k,
                       "total_steps": int(arrays[2].shape[0]),
                       "write_seq": int(ours.get("episodes_written", 0)) + k}
            try:
                json_bytes(ep_meta)
            except TypeError as e:
                raise DatasetError(f"{where}: info: not JSON-serialisable ({e})") from None
            prepared.append((arrays, ep_meta))
        size = 0
        for arrays, ep_meta in prepared:
            staging = self._data / f".staging-{os.getpid()}-{ep_meta['write_seq']}"
            shutil.rmtree(staging, ignore_errors=True)
            target = self._data / str(ep_meta["id"])
            try:
                size += _write_arrow_episode(staging, *arrays, None, ep_meta,
                                             durable=self._durable)
                if target.exists():
                    shutil.rmtree(target)
                os.rename(staging, target)
            except OSError as e:
                shutil.rmtree(staging, ignore_errors=True)
                if e.filename is None or not str(e.filename).startswith(str(staging)):
                    raise
                # Name the episode's place in the dataset, not the vanished staging copy.
                named = str(e.filename).replace(str(staging), str(target), 1)
                raise OSError(e.errno, f"{e.strerror} (episode not saved; the earlier "
                              "ones are intact)", named) from e
            except BaseException:
                shutil.rmtree(staging, ignore_errors=True)
                raise
        if not prepared:
            return
        if self._durable:
            _fsync_dir(self._data)
        for _, ep_meta in prepared:
            self._count(ep_meta)
        old_size = float(self._meta.get("dataset_size", 0.0))
        self._meta["dataset_size"] = round(old_size + size / 1e6, 3)
        self._save_meta()

    def last_episode_info(self) -> dict[str, Any] | None:
        """The metadata of the last saved episode, or None when the dataset is empty."""
        if self.num_episodes == 0:
            return None
        return _read_json(self._data / str(self.num_episodes - 1) / METADATA_FILE,
                          "episode metadata")

    def discard_last_episode(self) -> bool:
        """Remove the last saved episode; False when there is none."""
        if self.num_episodes == 0:
            return False
        index = self.num_episodes - 1
        ep_dir = self._data / str(index)
        em = _read_json(ep_dir / METADATA_FILE, "episode metadata")
        self._meta["total_episodes"] = index
        self._meta["total_steps"] = self.num_steps - int(em["total_steps"])
        self._save_meta()  # counted out first: a kill now leaves an orphan that is not adopted
        trash = self._data / f".trash-{os.getpid()}-{uuid.uuid4().hex[:8]}"
        os.rename(ep_dir, trash)
        shutil.rmtree(trash, ignore_errors=True)
        return True

    def close(self) -> None:
        """Release the dataset lock."""
        if not self._lock.closed:
            with contextlib.suppress(OSError):
                fcntl.flock(self._lock.fileno(), fcntl.LOCK_UN)
            self._lock.close()

    def __enter__(self) -> EpisodeWriter:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


# ----------------------------------------------------------------------------- reading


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
        parts["obs"].append(o[:-1])
        parts["next_obs"].append(o[1:])
        parts["action"].append(a)
        parts["reward"].append(r)
        parts["terminated"].append(te)
        parts["truncated"].append(tu)
        parts["source"].append(src)
        infos.append(ep["meta"])
    tr = Transition(*(np.concatenate(parts[k]) for k in Transition._fields)).to_numpy()
    if tr.size != meta["total_steps"]:
        raise DatasetError(
            f"{meta_file}: total_steps: says {meta['total_steps']}, episodes hold {tr.size}"
        )
    out = dataset_metadata(dataset_id, data_dir)
    out["episodes"] = infos
    return tr, out
