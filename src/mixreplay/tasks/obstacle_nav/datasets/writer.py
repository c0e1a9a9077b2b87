"""Writing datasets: `write_transitions` (a whole dataset, atomically) and `EpisodeWriter`
(appends episodes one by one, each durable on return; a kill loses at most the current one)."""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import os
import shutil
import time
import uuid
from pathlib import Path
from typing import Any

import numpy as np

from mixreplay.data.datasets.paths import (
    HDF5_FILE,
    METADATA_FILE,
    DatasetError,
    dataset_path,
    default_data_dir,
)
from mixreplay.data.transition import SOURCE_DEMO, SOURCE_SELF, Transition
from mixreplay.env.core import ACTION_DIM, EnvParams
from mixreplay.fileio import hold_lock, json_bytes, to_json_safe
from mixreplay.tasks.obstacle_nav.datasets.arrow import _read_arrow_episode, _write_arrow_episode
from mixreplay.tasks.obstacle_nav.datasets.hdf5 import _write_hdf5
from mixreplay.tasks.obstacle_nav.datasets.metadata import (
    _RESERVED,
    DATA_FORMATS,
    HDF5_DIGEST_KEY,
    META_KEY,
    SOURCE_FLAGS,
    _check_action_range,
    _check_episode_arrays,
    _check_source,
    _fsync_dir,
    _new_minari_metadata,
    _params_diff,
    _params_from,
    _read_json,
    _write_json,
)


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
            meta[META_KEY][HDF5_DIGEST_KEY] = hashlib.sha256(
                (data / HDF5_FILE).read_bytes()).hexdigest()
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
