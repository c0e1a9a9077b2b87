"""Checks of a study's inputs before any stage runs (so a bad value poisons nothing).

`check_study_inputs(cfg, out)` refuses, naming the option: an --out that is not a
writable folder, a --demos / --exploration id that is malformed, escapes its data
folder, is missing or has unreadable metadata, and a dataset whose recorded `source`
does not fit its role (unless --allow-source-mismatch), and a --demo-budget larger
than the --demos dataset. Sizes the config can check
alone (seed ranges, cell count, size ranges, learner memory) are `StudyConfig.validate`'s;
`check_memory(cfg)` refuses sizes whose arrays alone would not fit in the memory
available now. `check_output_dir(path, option)` is the folder check, shared with
`mixreplay explore`.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Any

from mixreplay.study.config import StudyConfig
from mixreplay.study.run_folder import StudyError

ROLE_SOURCES = {"demos": ("human", "scripted"), "exploration": ("self-exploration",)}
"""The dataset `source` values each role accepts (`mixed` datasets fit neither)."""


def transition_bytes(obs_dim: int = 22, action_dim: int = 5) -> int:
    """Bytes of one stored transition (obs, action, reward, next_obs and three flags), for
    observations of width `obs_dim` and actions of width `action_dim` (ObstacleNav's)."""
    import numpy as np

    from mixreplay.data.transition import FIELD_DTYPES

    width = {"obs": obs_dim, "next_obs": obs_dim, "action": action_dim}
    return sum(np.dtype(dtype).itemsize * width.get(k, 1) for k, dtype in FIELD_DTYPES.items())


def size_needs(cfg: StudyConfig) -> dict[str, tuple[int, str]]:
    """{size field: (bytes it allocates at least, what they are)}: low estimates, so that
    only what surely cannot fit is refused."""
    env = cfg.cell_env()
    spec = getattr(env, "spec", None)  # ObstacleNav's EnvParams has none
    if spec is None:
        per, max_steps = transition_bytes(env.obs_dim), env.max_steps
    else:
        per, max_steps = transition_bytes(spec.obs_dim, spec.action.dim), spec.max_steps
    room = cfg.episodes * max_steps if cfg.mode == "online" else 0
    activations = 8 * sum(int(h) for h in cfg.learner.hidden)  # actor and critic, float32
    needs = {"buffer_size": ((cfg.buffer_size + room) * per,
                             f"{per} bytes per replay slot"),
             "batch_size": (cfg.batch_size * (per + activations),
                            f"{per + activations} bytes per sampled transition and its "
                            "activations")}
    if cfg.exploration is None:
        needs["exploration_transitions"] = (cfg.exploration_transitions * per,
                                            f"{per} bytes per transition collected")
    if cfg.demos is None:
        needs["demo_transitions"] = (cfg.demo_transitions * per,
                                     f"{per} bytes per transition recorded")
    return needs


def check_memory(cfg: StudyConfig) -> None:
    """Refuse (StudyError naming the option and its value) a size whose arrays alone
    need more memory than is available now (`fileio.memory_problem`)."""
    from mixreplay.fileio import memory_problem

    for name, (need, unit) in size_needs(cfg).items():
        problem = memory_problem(need)
        if problem is not None:
            raise StudyError(f"--{name.replace('_', '-')} {getattr(cfg, name)}: {problem} "
                             f"({unit})")


def check_output_dir(path: str | os.PathLike, option: str, *, error: type[Exception] = StudyError
                     ) -> Path:
    """Create folder `path` if needed and prove it writable; else `error` naming `option`."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise error(f"{option} {path}: exists and is not a folder")
    try:
        path.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=path, prefix=".write-check-"):
            pass
    except OSError as e:
        raise error(f"{option} {path}: cannot write there ({e.strerror or e})") from None
    return path


def dataset_info(role: str, dataset_id: str, data_dir: str | None) -> dict[str, Any]:
    """The metadata of the dataset given as --`role`, refusing bad ids and missing data."""
    from mixreplay.tasks.obstacle_nav.datasets import DatasetError, dataset_metadata, dataset_path

    option = f"--{role}"
    try:
        path = dataset_path(dataset_id, data_dir)
    except DatasetError as e:
        raise StudyError(f"{option}: {e}") from None
    root = path.parents[len(Path(dataset_id).parts) - 1].resolve()
    if ".." in Path(dataset_id).parts or root not in path.resolve().parents:
        raise StudyError(f"{option} {dataset_id!r}: a dataset id may not leave its data folder "
                         f"({root})")
    try:
        return dataset_metadata(dataset_id, data_dir)
    except DatasetError as e:
        raise StudyError(f"{option} {dataset_id!r}: {e} (see --data-dir)") from None


def check_source(role: str, dataset_id: str, source: str, allow_mismatch: bool) -> bool:
    """True if the dataset's source fits `role`; False if it does not but is allowed."""
    allowed = ROLE_SOURCES[role]
    if source in allowed:
        return True
    if allow_mismatch:
        return False
    raise StudyError(
        f"--{role} {dataset_id!r}: its source is {source!r}, but --{role} takes "
        f"{' or '.join(repr(s) for s in allowed)} data (swapped --demos and --exploration?). "
        "Pass --allow-source-mismatch to use it anyway (the report then says so)."
    )


def _check_task_datasets(cfg: StudyConfig) -> None:
    """A task's --demos / --exploration Minari datasets: they exist, have actions, and
    their spaces and env id are the task's (StudyError naming the option)."""
    from mixreplay.data.datasets import DatasetError
    from mixreplay.data.datasets.minari_source import check_minari_dataset

    for role, dataset_id in (("demos", cfg.demos), ("exploration", cfg.exploration)):
        if dataset_id is None:
            continue
        try:
            check_minari_dataset(dataset_id, cfg.task(), cfg.data_dir)
        except DatasetError as e:
            raise StudyError(f"--{role}: {e}") from None


def check_study_inputs(cfg: StudyConfig, out: str | os.PathLike) -> dict[str, str]:
    """Refuse bad --out and dataset options before any stage runs.

    Returns {role: source} of each given dataset whose source does not fit its role
    (only when --allow-source-mismatch allows it; empty otherwise).
    """
    check_output_dir(out, "--out")
    mismatched: dict[str, str] = {}
    if not cfg.is_obstacle_nav():
        _check_task_datasets(cfg)
        return mismatched
    for role, dataset_id in (("demos", cfg.demos), ("exploration", cfg.exploration)):
        if dataset_id is None:
            continue
        info = dataset_info(role, dataset_id, cfg.data_dir)
        source = info["source"]
        if not check_source(role, dataset_id, source, cfg.allow_source_mismatch):
            mismatched[role] = source
        have = info.get("total_steps")
        if (role == "demos" and cfg.demo_budget is not None and isinstance(have, int)
                and cfg.demo_budget > have):
            raise StudyError(f"--demo-budget {cfg.demo_budget}: --demos {dataset_id!r} holds "
                             f"{have} transitions; the budget must be at most that")
    return mismatched
