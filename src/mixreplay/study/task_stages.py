"""The set-up stages of a study on a task other than ObstacleNav.

The same stages as ObstacleNav's (`tasks.obstacle_nav.stages`), with what a task offers:

- self-exploration (`task_exploration`): a given Minari dataset, or collected now by a
  learner trained from scratch on the task (the same learner and update schedule as the
  cells, in online mode), kept in the run folder as a safetensors file of transitions
  (`datasets/ID.safetensors`);
- demonstrations (`task_demos`): a given Minari dataset, or recorded now by the task's
  demonstrator (`tasks.demonstrators`, `demos.record_task`) as a Minari dataset in the
  run folder;
- evaluation seeds (`task_eval_seeds`): the fixed evaluation episodes' seeds, disjoint
  from every training episode's (a JAX task's: `study.evaluate.eval_layout_seeds`; a
  host task's: `study.host_training_loop.host_eval_seeds`). A task has no hard-disk
  oracle or physics planner: every seed counts as solvable and no planner verdict is
  recorded.

Sources are read back through `load_task_source`: a Minari dataset by
`data.datasets.minari_source` (its spaces and env id checked against the task), the
study's own self-exploration from its safetensors file.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from mixreplay.fileio import atomic_target, to_json_safe, write_json
from mixreplay.study.config import StudyConfig
from mixreplay.study.run_folder import DatasetRef, StudyError, read_stage, stage_path

TRANSITIONS_SUFFIX = ".safetensors"
"""File suffix of the study's own self-exploration of a task (its transitions' arrays)."""
KIND_MINARI = "minari"
"""DatasetRef.kind of a Minari dataset of a task (read by `minari_source`)."""
KIND_TRANSITIONS = "transitions"
"""DatasetRef.kind of the study's own self-exploration of a task (a safetensors file)."""


def transitions_file(data_dir: str | Path, dataset_id: str) -> Path:
    """The safetensors file of the study's self-exploration `dataset_id`."""
    return Path(data_dir) / (dataset_id.replace("/", "__") + TRANSITIONS_SUFFIX)


def save_transitions(path: Path, transitions: Any) -> None:
    """Write transitions as a safetensors file, atomically (no pickle)."""
    from safetensors.numpy import save_file

    tr = transitions.to_numpy()
    arrays = {name: np.ascontiguousarray(v) for name, v in zip(tr._fields, tr, strict=True)}
    arrays = {k: (v.astype(np.uint8) if v.dtype == np.bool_ else v) for k, v in arrays.items()}
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_target(path) as tmp:
        save_file(arrays, str(tmp))


def load_transitions_file(path: Path) -> Any:
    """The transitions `save_transitions` wrote (StudyError naming the file if unreadable)."""
    from safetensors.numpy import load_file

    from mixreplay.data.transition import FIELD_DTYPES, Transition

    try:
        arrays = load_file(str(path))
        return Transition(*(arrays[k].astype(FIELD_DTYPES[k]) for k in Transition._fields))
    except FileNotFoundError:
        raise StudyError(f"{path}: the study's self-exploration file is missing; delete "
                         "stages/exploration*.json to collect it again") from None
    except Exception as e:  # noqa: BLE001 (safetensors raises several types)
        raise StudyError(f"{path}: unreadable self-exploration file ({e})") from None


def load_task_source(ref: DatasetRef) -> Any:
    """The transitions of a task's source dataset (not yet digest-checked)."""
    from mixreplay.data.datasets import DatasetError
    from mixreplay.data.datasets.minari_source import load_minari_transitions
    from mixreplay.tasks.registry import get_task

    if ref.kind == KIND_TRANSITIONS:
        return load_transitions_file(transitions_file(ref.data_dir, ref.dataset_id))
    task = get_task(ref.env)
    try:
        transitions, _ = load_minari_transitions(ref.dataset_id, task, source=ref.role,
                                                 data_dir=ref.data_dir)
    except DatasetError as e:
        raise StudyError(str(e)) from None
    return transitions


def _source(ref: DatasetRef) -> Any:
    from mixreplay.study.stage_records import SourceDataset

    return SourceDataset(ref)


def _loaded_minari(cfg: StudyConfig, dataset_id: str, data_dir: str | None, role: str) -> Any:
    from mixreplay.data.mixing import transitions_digest
    from mixreplay.study.stage_records import SourceDataset

    ref = DatasetRef(dataset_id, data_dir, "", kind=KIND_MINARI, env=cfg.env, role=role)
    transitions = load_task_source(ref)
    return SourceDataset(DatasetRef(dataset_id, data_dir, transitions_digest(transitions),
                                    kind=KIND_MINARI, env=cfg.env, role=role), transitions)


def _given(cfg: StudyConfig, out: Path, name: str, dataset_id: str, role: str,
           console: Any) -> Any:
    from mixreplay.study.stage_records import (
        DATASET_KEYS,
        read_stage_record,
        write_dataset_record,
    )

    record = read_stage_record(out, name, DATASET_KEYS, console)
    if record and record["dataset_id"] == dataset_id and record["data_dir"] == cfg.data_dir \
            and record.get("env") == cfg.env:
        return _source(DatasetRef(dataset_id, cfg.data_dir, record["digest"],
                                  kind=KIND_MINARI, env=cfg.env, role=role))
    source = _loaded_minari(cfg, dataset_id, cfg.data_dir, role)
    return write_dataset_record(out, name, source, made_by_study=False, env=cfg.env)


def task_exploration(cfg: StudyConfig, out: Path, console: Any, seed: int, name: str) -> Any:
    """The self-exploration of data seed `seed` on the study's task (stage `name`)."""
    from mixreplay.study.stage_records import (
        DATASET_KEYS,
        read_stage_record,
        write_dataset_record,
    )

    if cfg.exploration is not None:
        return _given(cfg, out, name, cfg.exploration, "exploration", console)
    from mixreplay.study.training_loop import TrainConfig

    train_cfg = TrainConfig(mode="online", update_schedule=cfg.update_schedule,
                            updates_per_episode=cfg.updates_per_episode,
                            update_every_steps=cfg.update_every_steps,
                            learning_starts=cfg.learning_starts,
                            buffer_capacity=cfg.exploration_transitions)
    settings = {"env": cfg.env, "success": cfg.success, "max_steps": cfg.max_steps,
                "transitions": cfg.exploration_transitions, "seed": seed,
                "learner": cfg.learner_config().to_dict(), "train": train_cfg.to_dict()}
    record = read_stage_record(out, name, DATASET_KEYS, console)
    data_dir = str(out / "datasets")
    dataset_id = f"mixreplay/study-exploration-s{seed}-v0"
    if record and record.get("settings") == to_json_safe(settings):
        return _source(DatasetRef(dataset_id, data_dir, record["digest"],
                                  kind=KIND_TRANSITIONS, env=cfg.env, role="exploration"))
    console.print(f"[bold]self-exploration[/] (data seed {seed}): collecting "
                  f"{cfg.exploration_transitions} transitions of {cfg.env} with a learner "
                  "trained from scratch")
    from mixreplay.data.mixing import transitions_digest
    from mixreplay.study.stage_records import SourceDataset
    from mixreplay.study.task_exploration import explore_task

    res = explore_task(cfg.task(), cfg.exploration_transitions, seed, train_cfg,
                       cfg.learner_config(), console=console)
    save_transitions(transitions_file(data_dir, dataset_id), res.transitions)
    digest = transitions_digest(res.transitions)
    console.print(f"  exploration agent: {res.episodes} episodes, {res.updates} updates; "
                  f"success in {res.success_rate:.1f}% of its episodes, mean return "
                  f"{res.mean_return:.1f}")
    info = {"episodes": res.episodes, "updates": res.updates,
            "train_success_rate": res.success_rate, "train_mean_return": res.mean_return}
    source = SourceDataset(DatasetRef(dataset_id, data_dir, digest, kind=KIND_TRANSITIONS,
                                      env=cfg.env, role="exploration"), res.transitions)
    return write_dataset_record(out, name, source, made_by_study=True, settings=settings,
                                info=info, env=cfg.env)


def task_demos(cfg: StudyConfig, out: Path, console: Any, seed: int, name: str) -> Any:
    """The demonstrations of data seed `seed` on the study's task (stage `name`): the
    given Minari dataset, or the task's demonstrator's, recorded once."""
    from mixreplay.study.stage_records import (
        DATASET_KEYS,
        read_stage_record,
        write_dataset_record,
    )

    if cfg.demos is not None:
        return _given(cfg, out, name, cfg.demos, "demos", console)
    from mixreplay.demos import record_task

    demonstrator = cfg.task_demonstrator()
    gym_id = cfg._gymnasium_id()
    settings = {"env": cfg.env, "demonstrator": demonstrator,
                "transitions": cfg.demo_transitions, "seed": seed}
    record = read_stage_record(out, name, DATASET_KEYS, console)
    data_dir = str(out / "datasets")
    dataset_id = f"mixreplay/study-{demonstrator}-s{seed}-v0"
    if record and record.get("settings") == to_json_safe(settings):
        return _source(DatasetRef(dataset_id, data_dir, record["digest"], kind=KIND_MINARI,
                                  env=cfg.env, role="demos"))
    console.print(f"[bold]demonstrations[/] (data seed {seed}): {cfg.demo_transitions} "
                  f"transitions of {gym_id} from the {demonstrator} demonstrator")
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeRemainingColumn

    with Progress("{task.description}", BarColumn(), MofNCompleteColumn(),
                  TimeRemainingColumn(), console=console) as bar:
        job = bar.add_task(f"{demonstrator} demonstrations", total=cfg.demo_transitions)
        done = record_task.record(gym_id, demonstrator, dataset_id,
                                  count=cfg.demo_transitions, seed=seed, data_dir=data_dir,
                                  overwrite=True, success=cfg.task().spec.success,
                                  progress=lambda n: bar.advance(job, n))
    info = {"transitions": done.transitions, "episodes": done.episodes,
            "successes": done.successes, "demonstrator": demonstrator}
    return write_dataset_record(out, name, _loaded_minari(cfg, dataset_id, data_dir, "demos"),
                                made_by_study=True, settings=settings, info=info, env=cfg.env)


def task_eval_seeds(cfg: StudyConfig, out: Path, console: Any = None) -> dict[str, Any]:
    """The fixed evaluation seeds of the study's task (once), in the record format of
    ObstacleNav's evaluation layouts (every seed solvable, no planner verdicts)."""
    from mixreplay.study.stage_records import EVAL_LAYOUT_KEYS, read_stage_record

    record = read_stage_record(out, "eval_layouts", EVAL_LAYOUT_KEYS, console)
    if record and record.get("env") == cfg.env and all(
            isinstance(record[k], list) and len(record[k]) == cfg.eval_layouts
            for k in ("seeds", "solvable", "min_steps")):
        return record
    task = cfg.task()
    if task.spec.kind == "jax":
        from mixreplay.study.evaluate import eval_layout_seeds

        seeds = [int(s) for s in eval_layout_seeds(cfg.eval_layouts)]
    else:
        from mixreplay.study.evaluate import host_eval_seeds

        seeds = [int(s) for s in host_eval_seeds(cfg.eval_layouts)]
    n = len(seeds)
    write_json(stage_path(out, "eval_layouts"), {
        "env": cfg.env, "seeds": seeds, "solvable": [True] * n, "length": [0.0] * n,
        "min_steps": [0] * n, "physics_solved": None, "physics_steps": None,
        "physics_lower_bound": None})
    return read_stage(out, "eval_layouts")
