"""Record a task demonstrator's episodes as a Minari dataset.

`record(task_id, demonstrator, dataset_id, count=N, ...)` plays whole episodes of a
demonstrator of `tasks.demonstrators` on the Gymnasium task, episode `i` reset with
seed `seed + i` (the demonstrator's noise too), until at least `count` transitions are
collected, through `minari.DataCollector` and `create_dataset`. The dataset is built
in a hidden folder of the data directory and renamed into place once complete, so a
kill leaves either no dataset or a whole one (and a hidden folder the next run
removes). Its `metadata.json` carries our `mixreplay` key, as every dataset the project
writes does: source `scripted`, the demonstrator's name and settings, the env id, the
seeds, the package version.

Running the same recording again finds the dataset complete and writes nothing; an
existing dataset made otherwise is refused unless `overwrite` (which replaces it only
once the new one is complete).
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import shutil
import time
import warnings
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from mixreplay.data.datasets.paths import META_KEY, METADATA_FILE, DatasetError, dataset_path
from mixreplay.fileio import locked, read_json, write_json
from mixreplay.tasks import demonstrators
from mixreplay.tasks.spec import SuccessRule

PARTIAL = ".partial-"
"""Infix of the hidden folders a recording is built in (`.NAME.partial-PID`)."""
SETTING_KEYS = ("env_id", "demonstrator_name", "demonstrator", "episode_seed", "count")
"""The stored settings that decide whether an existing dataset is this recording."""


@dataclasses.dataclass(frozen=True)
class Recorded:
    """What `record` did."""

    path: Path
    """The dataset's directory (`DATA_DIR/ID`)."""
    episodes: int
    """Episodes in the dataset."""
    transitions: int
    """Transitions in the dataset."""
    added: int
    """Transitions recorded by this call (0 when the dataset was already complete)."""
    successes: int
    """Episodes of the dataset the task's success rule counts as successes."""


def _flat(dataset_id: str) -> str:
    return dataset_id.replace("/", "__")


@contextlib.contextmanager
def datasets_path(path: Path) -> Iterator[None]:
    """`MINARI_DATASETS_PATH=path` for the block (Minari reads it when it builds)."""
    old = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(path)
    try:
        yield
    finally:
        if old is None:
            os.environ.pop("MINARI_DATASETS_PATH", None)
        else:
            os.environ["MINARI_DATASETS_PATH"] = old


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def remove_stale_partials(root: Path, dataset_id: str) -> None:
    """Delete the hidden build folders of `dataset_id` whose process has ended. A
    replaced dataset set aside (`-old`) by a process killed before the new one was
    renamed in is put back instead, when the dataset is missing."""
    prefix = f".{_flat(dataset_id)}{PARTIAL}"
    if not root.is_dir():
        return
    path = dataset_path(dataset_id, root)
    for entry in sorted(root.iterdir()):
        if entry.name.startswith(prefix):
            pid = entry.name[len(prefix):].removesuffix("-old")
            if pid.isdigit() and _alive(int(pid)):
                continue
            if entry.name.endswith("-old") and not path.exists():
                os.rename(entry, path)
            else:
                shutil.rmtree(entry, ignore_errors=True)


def stored_settings(path: Path) -> dict[str, Any] | None:
    """The recording settings stored in the dataset at `path` (None if it has none)."""
    try:
        meta = read_json(path / "data" / METADATA_FILE, "Minari metadata", error=DatasetError)
    except DatasetError:
        return None
    ours = meta.get(META_KEY) if isinstance(meta, dict) else None
    if not isinstance(ours, dict):
        return None
    return {k: ours.get(k) for k in SETTING_KEYS}


def play_episode(env: Any, policy: Any, seed: int) -> tuple[int, float, bool, bool]:
    """One episode of `policy` on `env` reset with `seed`: (steps, return, terminated,
    info['success'] or info['is_success'] was true at some step)."""
    obs, info = env.reset(seed=seed)
    policy.reset(seed)
    steps, ret = 0, 0.0
    hit = bool(info.get("success", info.get("is_success", False)))
    while True:
        obs, reward, terminated, truncated, info = env.step(policy(obs))
        steps += 1
        ret += float(reward)
        hit = hit or bool(info.get("success", info.get("is_success", False)))
        if terminated or truncated:
            return steps, ret, bool(terminated), hit


def record(task_id: str, demonstrator: str, dataset_id: str, *, count: int, seed: int = 0,
           noise: float = 0.0, data_dir: str | os.PathLike, overwrite: bool = False,
           success: SuccessRule | None = None,
           progress: Callable[[int], None] | None = None) -> Recorded:
    """Record at least `count` transitions (whole episodes) of `demonstrator` on
    `task_id` as Minari dataset `dataset_id` in `data_dir`.

    `success` decides which episodes count as successes (stored with the count in the
    metadata; default: the task's rule in `tasks.demonstrators.SUCCESS`, else
    info['success']). `progress(n)`
    is called with each episode's transitions. Raises DatasetError for an existing
    dataset of other settings (without `overwrite`), a dataset id Minari cannot load,
    or a recording of the same id already running.
    """
    import minari

    import mixreplay

    if count < 1:
        raise ValueError(f"count: must be >= 1, got {count}")
    if success is None:
        success = demonstrators.SUCCESS.get(task_id, SuccessRule("info", key="success"))
    path = dataset_path(dataset_id, data_dir).absolute()
    root = Path(data_dir).absolute()
    settings_probe = {"env_id": task_id, "demonstrator_name": demonstrator,
                      "episode_seed": seed, "count": count}
    root.mkdir(parents=True, exist_ok=True)
    lock = root / f".{_flat(dataset_id)}.lock"
    with locked(lock, f"{path}: another process is recording this dataset",
                error=DatasetError):
        remove_stale_partials(root, dataset_id)
        env = demonstrators.make_env(task_id)
        try:
            policy = demonstrators.make(task_id, demonstrator, env, noise=noise)
            settings = {**settings_probe, "demonstrator": policy.settings()}
            if path.exists():
                stored = stored_settings(path)
                if stored == settings and not overwrite:
                    meta = read_json(path / "data" / METADATA_FILE, "Minari metadata",
                                     error=DatasetError)
                    return Recorded(path, int(meta["total_episodes"]),
                                    int(meta["total_steps"]), 0,
                                    int(meta[META_KEY].get("successes", 0)))
                if not overwrite:
                    raise DatasetError(
                        f"{path}: exists with other settings (use --overwrite to replace "
                        "it, or another --dataset)")
            build = root / f".{_flat(dataset_id)}{PARTIAL}{os.getpid()}"
            shutil.rmtree(build, ignore_errors=True)
            build.mkdir(parents=True)
            try:
                with datasets_path(build):
                    collector = minari.DataCollector(env, record_infos=False)
                    steps = episodes = successes = 0
                    while steps < count:
                        n, ret, terminated, hit = play_episode(collector, policy,
                                                               seed + episodes)
                        steps += n
                        episodes += 1
                        successes += int(success.decide(terminated, ret, hit))
                        if progress is not None:
                            progress(n)
                    with warnings.catch_warnings():
                        # Minari recommends a code permalink, an email and an eval env;
                        # the metadata's mixreplay key says how the data was made.
                        warnings.simplefilter("ignore", UserWarning)
                        _create(collector, dataset_id, task_id, demonstrator, noise, seed,
                                episodes)
                    collector.close()
                built = build / dataset_id
                meta_path = built / "data" / METADATA_FILE
                meta = read_json(meta_path, "Minari metadata", error=DatasetError)
                now = time.strftime("%Y-%m-%dT%H:%M:%S%z")
                meta[META_KEY] = {"source": "scripted", "operator": "scripted",
                                  "operators": ["scripted"], **settings,
                                  "package_version": mixreplay.__version__,
                                  "created": now, "updated": now,
                                  "episodes_written": episodes, "successes": successes,
                                  "success_rule": success.to_dict()}
                write_json(meta_path, meta, indent=1, sort_keys=False,
                           trailing_newline=False, durable=True)
                move_into_place(build, dataset_id, path, root)
            finally:
                shutil.rmtree(build, ignore_errors=True)
        finally:
            env.close()
    return Recorded(path, episodes, steps, steps, successes)


def _create(collector: Any, dataset_id: str, task_id: str, demonstrator: str, noise: float,
            seed: int, episodes: int) -> None:
    collector.create_dataset(
        dataset_id,
        algorithm_name=f"mixreplay demos: {demonstrator} demonstrator",
        author="scripted",
        description=(f"{task_id} episodes of the scripted {demonstrator} demonstrator "
                     f"(noise {noise:g}), episode seeds {seed} to {seed + episodes - 1}"),
    )


def move_into_place(build: Path, dataset_id: str, path: Path, root: Path) -> None:
    """Rename the built dataset to `path` (replacing an old one only now), bringing the
    namespace's Minari metadata file when the namespace is new."""
    if "/" in dataset_id:
        namespace = dataset_id.rsplit("/", 1)[0]
        made = build / namespace / "namespace_metadata.json"
        target = root / namespace / "namespace_metadata.json"
        if made.exists() and not target.exists():
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(made, target)
    path.parent.mkdir(parents=True, exist_ok=True)
    old = None
    if path.exists():
        old = root / f".{_flat(dataset_id)}{PARTIAL}{os.getpid()}-old"
        shutil.rmtree(old, ignore_errors=True)
        os.rename(path, old)
    os.rename(build / dataset_id, path)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)
