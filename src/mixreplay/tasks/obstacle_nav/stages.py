"""The study's set-up stages on ObstacleNav: its self-exploration, its demonstrations, its
evaluation layouts.

`study.setup_stages` calls these for ObstacleNav (and `study.task_stages`' for any other
task); each is done once and recorded in `stages/` of the run folder, in the records of
`study.stage_records`:

- self-exploration (`nav_exploration`): the given dataset, or collected now by a learner
  trained from scratch (`self_exploration.run_explore`), an ObstacleNav dataset in the
  run folder;
- demonstrations (`nav_demos`): the given dataset, or recorded now by the scripted path
  follower, the physics planner's expert or one of `demos.demonstrators`;
- evaluation layouts (`nav_eval_layouts`): the fixed layouts with the hard-disk oracle's
  and the physics planner's answer for each.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from mixreplay.fileio import to_json_safe, write_json
from mixreplay.study.config import StudyConfig
from mixreplay.study.run_folder import (
    DatasetRef,
    StudyError,
    certificates_path,
    read_stage,
    stage_path,
)
from mixreplay.study.stage_records import (
    DATASET_KEYS,
    EVAL_LAYOUT_KEYS,
    SourceDataset,
    read_stage_record,
    write_dataset_record,
)


def _loaded(dataset_id: str, data_dir: str | None) -> SourceDataset:
    """A dataset loaded now, its digest computed from what was loaded."""
    from mixreplay.data.mixing import transitions_digest
    from mixreplay.tasks.obstacle_nav.datasets import DatasetError, load_transitions

    try:
        transitions, _ = load_transitions(dataset_id, data_dir=data_dir)
    except DatasetError as e:
        raise StudyError(str(e)) from None
    return SourceDataset(DatasetRef(dataset_id, data_dir, transitions_digest(transitions)),
                         transitions)


def _given_dataset(out: Path, name: str, dataset_id: str, data_dir: str | None,
                   console: Any = None) -> SourceDataset:
    record = read_stage_record(out, name, DATASET_KEYS, console)
    if record and record["dataset_id"] == dataset_id and record["data_dir"] == data_dir:
        return SourceDataset(DatasetRef(dataset_id, data_dir, record["digest"]))
    return write_dataset_record(out, name, _loaded(dataset_id, data_dir), made_by_study=False)


def nav_exploration(cfg: StudyConfig, out: Path, console: Any, seed: int,
                    name: str) -> SourceDataset:
    """The self-exploration dataset of data seed `seed` (stage `name`): the given one, or
    collected now (once)."""
    if cfg.exploration is not None:
        return _given_dataset(out, name, cfg.exploration, cfg.data_dir, console)
    from mixreplay.study.training_loop import TrainConfig

    train_cfg = TrainConfig(mode="online", update_schedule=cfg.update_schedule,
                            updates_per_episode=cfg.updates_per_episode,
                            update_every_steps=cfg.update_every_steps,
                            learning_starts=cfg.learning_starts)
    settings = {"transitions": cfg.exploration_transitions, "seed": seed,
                "learner": cfg.learner_config().to_dict(), "train": train_cfg.to_dict()}
    record = read_stage_record(out, name, DATASET_KEYS, console)
    data_dir = str(out / "datasets")
    dataset_id = f"mixreplay/study-exploration-s{seed}-v0"
    if record and record.get("settings") == to_json_safe(settings):
        return SourceDataset(DatasetRef(record["dataset_id"], data_dir, record["digest"]))
    console.print(f"[bold]self-exploration[/] (data seed {seed}): collecting "
                  f"{cfg.exploration_transitions} transitions with a learner trained from "
                  "scratch")
    from mixreplay.tasks.obstacle_nav.self_exploration import run_explore

    res = run_explore(
        transitions=cfg.exploration_transitions, seed=seed, train_cfg=train_cfg,
        learner_cfg=cfg.learner_config(), dataset_id=dataset_id, data_dir=data_dir,
        work_dir=out / "work" / name, eval_layouts=cfg.eval_layouts,
        overwrite=True, progress=True,
    )
    info = {"episodes": res.episodes, "updates": res.updates,
            "agent_sha256": res.agent_sha256, "eval_success_rate": res.success_rate,
            "eval_mean_steps": res.mean_steps, "eval_layouts": res.eval_layouts}
    steps = (f"mean steps {res.mean_steps:.1f}" if math.isfinite(res.mean_steps)
             else "no successes")
    console.print(f"  exploration agent: {res.episodes} episodes, {res.updates} updates; "
                  f"evaluation success {res.success_rate:.1f}%, {steps}")
    return write_dataset_record(out, name, _loaded(dataset_id, data_dir), made_by_study=True,
                                settings=settings, info=info)


def nav_demos(cfg: StudyConfig, out: Path, console: Any, seed: int, name: str,
              base_name: str) -> SourceDataset:
    """The demonstrations of data seed `seed` (stage `name`, `base_name` before any -dS):
    the given dataset, or those of cfg.demonstrator (recorded once)."""
    if cfg.demos is not None:
        return _given_dataset(out, name, cfg.demos, cfg.data_dir, console)
    settings: dict[str, Any] = {"transitions": cfg.demo_transitions, "seed": seed}
    if cfg.demonstrator != "path":
        settings["demonstrator"] = cfg.demonstrator
    record = read_stage_record(out, name, DATASET_KEYS, console)
    data_dir = str(out / "datasets")
    kind = "scripted" if cfg.demonstrator == "path" else cfg.demonstrator
    count = f"-n{cfg.demo_transitions}" if base_name.endswith(f"-n{cfg.demo_transitions}") \
        else ""
    dataset_id = f"mixreplay/study-{kind}{count}-s{seed}-v0"
    if record and record.get("settings") == to_json_safe(settings):
        return SourceDataset(DatasetRef(record["dataset_id"], data_dir, record["digest"]))
    console.print(f"[bold]demonstrations[/] (data seed {seed}): {cfg.demo_transitions} "
                  f"transitions from the {_demo_label(cfg.demonstrator)} demonstrator")
    info = _record_demos(cfg.demonstrator, dataset_id, data_dir, cfg.demo_transitions, seed,
                         console)
    return write_dataset_record(out, name, _loaded(dataset_id, data_dir), made_by_study=True,
                                settings=settings, info=info)


def _demo_label(name: str) -> str:
    return "scripted" if name == "path" else name


def _record_demos(name: str, dataset_id: str, data_dir: str, count: int, seed: int,
                  console: Any) -> dict[str, Any]:
    """Record (or finish recording) the demonstrations of demonstrator `name`: `path`
    (the scripted path follower), `expert`, or one of `demos.demonstrators`; resumable."""
    import dataclasses
    import functools

    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeRemainingColumn

    from mixreplay.demos import demonstrators
    from mixreplay.demos.demonstrators import expert
    from mixreplay.demos.demonstrators import path_follower as scripted
    from mixreplay.env.core import EnvParams
    from mixreplay.env.physics_planner import PlannerSettings
    from mixreplay.tasks.obstacle_nav.datasets import EpisodeWriter

    params = EnvParams()
    settings: Any
    if name == "path":
        settings = scripted.DemoSettings()
        described = scripted.settings_dict(settings)
        meta = {"demonstrator": described, "seed": seed}
        generate: Any = scripted.generate
    elif name == "expert":
        settings = scripted.DemoSettings()
        described = dataclasses.asdict(settings)
        meta = {"demonstrator": described, "demonstrator_kind": "expert",
                "planner": dataclasses.asdict(PlannerSettings()), "seed": seed}
        generate = expert.generate
    else:
        settings = demonstrators.get(name).defaults
        described = dataclasses.asdict(settings)
        meta = {"demonstrator": described, "demonstrator_name": name, "seed": seed}
        generate = functools.partial(demonstrators.generate, name)
    with EpisodeWriter(dataset_id, source="scripted", metadata=meta, env_params=params,
                       data_dir=data_dir) as writer, Progress(
            "{task.description}", BarColumn(), MofNCompleteColumn(), TimeRemainingColumn(),
            console=console) as bar:
        task = bar.add_task(f"{_demo_label(name)} demonstrations", total=count,
                            completed=min(writer.num_steps, count))
        generate(writer, count, seed, settings, params, progress=lambda n: bar.advance(task, n))
        info: dict[str, Any] = {"transitions": writer.num_steps, "episodes": writer.num_episodes}
        if name != "path":
            info["demonstrator"] = name
        return {**info, "settings": described}


def nav_eval_layouts(cfg: StudyConfig, out: Path, console: Any = None) -> dict[str, Any]:
    """The fixed evaluation layouts, the hard-disk oracle's and the physics planner's
    answer for each (once)."""
    record = read_stage_record(out, "eval_layouts", EVAL_LAYOUT_KEYS, console)
    if record and all(isinstance(record[k], list) and len(record[k]) == cfg.eval_layouts
                      for k in EVAL_LAYOUT_KEYS):
        return record
    import numpy as np

    from mixreplay.env.core import EnvParams
    from mixreplay.env.hard_disk_oracle import plan_seeds
    from mixreplay.env.physics_planner import plan_physics
    from mixreplay.study.evaluate import eval_layout_seeds
    from mixreplay.tasks.obstacle_nav.episodes import certificates_record

    seeds = [int(s) for s in eval_layout_seeds(cfg.eval_layouts)]
    plans = plan_seeds(seeds, EnvParams())
    if console is not None:
        console.print(f"[bold]evaluation layouts[/]: planning {len(seeds)} layouts on the "
                      "env's physics")
    physics = plan_physics(np.asarray(seeds, np.int64), EnvParams())  # certified: physics_planner
    # The certificates themselves, for the report's gallery: a file of its own, written
    # before the stage's record (which says the stage is done) and the same as ever.
    write_json(certificates_path(out), certificates_record(seeds, physics, EnvParams()))
    write_json(stage_path(out, "eval_layouts"), {
        "seeds": seeds, "solvable": [bool(p.solvable) for p in plans],
        "length": [float(p.length) for p in plans],
        "min_steps": [int(p.min_steps) for p in plans],
        "physics_solved": [bool(x) for x in physics.solved],
        "physics_steps": [int(n) if ok else 0 for ok, n in zip(physics.solved, physics.steps,
                                                              strict=True)],
        "physics_lower_bound": [int(b) for b in physics.lower_bound]})
    return read_stage(out, "eval_layouts")
