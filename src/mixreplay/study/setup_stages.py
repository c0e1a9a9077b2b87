"""The study's stages before the cells: datasets, evaluation layouts, mixed buffers.

Each stage is done once and recorded in `stages/` (or `mixed/`) of the run folder;
run again, it reuses its record when the settings match. The dataset stages return
a `SourceDataset`: the reference the cells use, plus the transitions if the stage
loaded them, so the stages after it (and a backend that shares data) do not load
them again.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rich.markup import escape

from mixreplay.fileio import to_json_safe, write_json
from mixreplay.study.cell import load_source
from mixreplay.study.config import SWEEP_FIELDS, StudyConfig
from mixreplay.study.run_folder import (
    STUDY_FILE,
    DatasetRef,
    StudyError,
    certificates_path,
    mixed_file,
    mixed_path,
    read_stage,
    read_study_config,
    stage_path,
)


@dataclass
class SourceDataset:
    """A source dataset of the study: its reference and, once loaded, its transitions."""

    ref: DatasetRef
    transitions: Any = None  # Transition, if loaded

    def load(self) -> Any:
        """The transitions (loaded from disk, digest-checked, on first use)."""
        if self.transitions is None:
            self.transitions = load_source(self.ref)
        return self.transitions


def check_run_folder(cfg: StudyConfig, out: Path) -> None:
    """Refuse to resume a run folder made with different result-deciding settings."""
    if not (out / STUDY_FILE).exists():
        return
    old = read_study_config(out).fingerprint(exclude=SWEEP_FIELDS)
    new = cfg.fingerprint(exclude=SWEEP_FIELDS)
    differ = [k for k in sorted(set(old) | set(new)) if old.get(k) != new.get(k)]
    if differ:
        detail = "; ".join(f"{k}: was {old.get(k)!r}, now {new.get(k)!r}" for k in differ)
        raise StudyError(
            f"{out} holds a study made with other settings ({detail}). Use another --out "
            "folder, or the same settings to resume it (only ratios and seeds may change)."
        )


_DATASET_KEYS = ("dataset_id", "data_dir", "digest")


def _stage_record(out: Path, name: str, keys: tuple[str, ...], console: Any
                  ) -> dict[str, Any] | None:
    """The stage's record; None (the stage is redone, saying so) if it is unreadable."""
    try:
        return read_stage(out, name, keys)
    except StudyError as e:
        if console is None:
            from rich.console import Console

            console = Console(stderr=True)
        console.print(f"[yellow]{escape(str(e))}[/]; redoing the stage", highlight=False,
                      soft_wrap=True)
        return None


def _loaded(dataset_id: str, data_dir: str | None) -> SourceDataset:
    """A dataset loaded now, its digest computed from what was loaded."""
    from mixreplay.data.datasets import DatasetError, load_transitions
    from mixreplay.data.mixing import transitions_digest

    try:
        transitions, _ = load_transitions(dataset_id, data_dir=data_dir)
    except DatasetError as e:
        raise StudyError(str(e)) from None
    return SourceDataset(DatasetRef(dataset_id, data_dir, transitions_digest(transitions)),
                         transitions)


def _record(out: Path, name: str, source: SourceDataset, **fields: Any) -> SourceDataset:
    ref = source.ref
    kind = {} if ref.kind == "mixreplay" else {"kind": ref.kind}
    write_json(stage_path(out, name), {"dataset_id": ref.dataset_id, "data_dir": ref.data_dir,
                                       "digest": ref.digest, **kind, **fields})
    return source


def _given_dataset(out: Path, name: str, dataset_id: str, data_dir: str | None,
                   console: Any = None) -> SourceDataset:
    record = _stage_record(out, name, _DATASET_KEYS, console)
    if record and record["dataset_id"] == dataset_id and record["data_dir"] == data_dir:
        return SourceDataset(DatasetRef(dataset_id, data_dir, record["digest"]))
    return _record(out, name, _loaded(dataset_id, data_dir), made_by_study=False)


def stage_name(cfg: StudyConfig, base: str, data_seed: int) -> str:
    """The record name of a dataset stage: `base` (shared data) or `base-dS` (per-seed)."""
    return base if cfg.data_seeds == "shared" else f"{base}-d{data_seed}"


def stage_exploration(cfg: StudyConfig, out: Path, console: Any,
                      data_seed: int | None = None) -> SourceDataset:
    """The self-exploration dataset of `data_seed` (default: cfg.data_seed): the given
    one, or collected now (once)."""
    seed = cfg.data_seed if data_seed is None else data_seed
    name = stage_name(cfg, "exploration", seed)
    if not cfg.is_obstacle_nav():
        from mixreplay.study.task_stages import task_exploration

        return task_exploration(cfg, out, console, seed, name)
    if cfg.exploration is not None:
        return _given_dataset(out, name, cfg.exploration, cfg.data_dir, console)
    from mixreplay.study.training_loop import TrainConfig

    train_cfg = TrainConfig(mode="online", update_schedule=cfg.update_schedule,
                            updates_per_episode=cfg.updates_per_episode,
                            update_every_steps=cfg.update_every_steps,
                            learning_starts=cfg.learning_starts)
    settings = {"transitions": cfg.exploration_transitions, "seed": seed,
                "learner": cfg.learner_config().to_dict(), "train": train_cfg.to_dict()}
    record = _stage_record(out, name, _DATASET_KEYS, console)
    data_dir = str(out / "datasets")
    dataset_id = f"mixreplay/study-exploration-s{seed}-v0"
    if record and record.get("settings") == to_json_safe(settings):
        return SourceDataset(DatasetRef(record["dataset_id"], data_dir, record["digest"]))
    console.print(f"[bold]self-exploration[/] (data seed {seed}): collecting "
                  f"{cfg.exploration_transitions} transitions with a learner trained from "
                  "scratch")
    from mixreplay.study.self_exploration import run_explore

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
    return _record(out, name, _loaded(dataset_id, data_dir), made_by_study=True,
                   settings=settings, info=info)


def demos_stage_base(cfg: StudyConfig, base: StudyConfig | None = None) -> str:
    """The record name (before any -dS) of the demonstrations `cfg` uses: `demos` for
    the study's own (the path follower's, or the --demos dataset), `demos-NAME` for
    another demonstrator's (`-nN` if a variant records another count), `demos-given-HASH`
    for a variant's own --demos dataset."""
    base = base or cfg
    if cfg.demos is not None:
        if (cfg.demos, cfg.data_dir) == (base.demos, base.data_dir):
            return "demos"
        import hashlib

        return "demos-given-" + hashlib.sha256(cfg.demos.encode()).hexdigest()[:10]
    name = "demos" if cfg.demonstrator == "path" else f"demos-{cfg.demonstrator}"
    if cfg.demo_transitions != base.demo_transitions:
        name += f"-n{cfg.demo_transitions}"
    return name


def stage_demos(cfg: StudyConfig, out: Path, console: Any,
                data_seed: int | None = None, base: StudyConfig | None = None
                ) -> SourceDataset:
    """The demonstrations of `data_seed` (default: cfg.data_seed): the given dataset, or
    those of cfg.demonstrator (recorded once). `base`: the study's settings when `cfg`
    is a variant's (names the record, `demos_stage_base`)."""
    seed = cfg.data_seed if data_seed is None else data_seed
    base_name = demos_stage_base(cfg, base)
    name = stage_name(cfg, base_name, seed)
    if not cfg.is_obstacle_nav():
        from mixreplay.study.task_stages import task_demos

        return task_demos(cfg, out, console, seed, name)
    if cfg.demos is not None:
        return _given_dataset(out, name, cfg.demos, cfg.data_dir, console)
    settings: dict[str, Any] = {"transitions": cfg.demo_transitions, "seed": seed}
    if cfg.demonstrator != "path":
        settings["demonstrator"] = cfg.demonstrator
    record = _stage_record(out, name, _DATASET_KEYS, console)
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
    return _record(out, name, _loaded(dataset_id, data_dir), made_by_study=True,
                   settings=settings, info=info)


def demo_quality(demos: Any) -> dict[str, Any]:
    """How good a set of demonstrations is: its episodes' success rate (%) and mean
    steps of successful episodes (episodes end at terminated or truncated)."""
    import numpy as np

    term = np.asarray(demos.terminated, bool)
    ends = term | np.asarray(demos.truncated, bool)
    if ends.size and not ends[-1]:
        ends[-1] = True  # a last, cut episode (a budget) counts as ended, unsolved
    idx = np.flatnonzero(ends)
    lengths = np.diff(np.r_[-1, idx])
    won = term[idx]
    return {"episodes": int(idx.size), "success_rate": float(100 * won.mean()) if idx.size
            else 0.0, "mean_steps": float(lengths[won].mean()) if won.any() else None}


def _demo_label(name: str) -> str:
    return "scripted" if name == "path" else name


def _record_demos(name: str, dataset_id: str, data_dir: str, count: int, seed: int,
                  console: Any) -> dict[str, Any]:
    """Record (or finish recording) the demonstrations of demonstrator `name`: `path`
    (the scripted path follower), `expert`, or one of `demos.demonstrators`; resumable."""
    import dataclasses
    import functools

    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeRemainingColumn

    from mixreplay.data.datasets import EpisodeWriter
    from mixreplay.demos import demonstrators
    from mixreplay.demos.demonstrators import expert
    from mixreplay.demos.demonstrators import path_follower as scripted
    from mixreplay.env.core import EnvParams
    from mixreplay.env.physics_planner import PlannerSettings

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


_LAYOUT_KEYS = ("seeds", "solvable", "length", "min_steps", "physics_solved", "physics_steps",
                "physics_lower_bound")


def stage_eval_layouts(cfg: StudyConfig, out: Path, console: Any = None) -> dict[str, Any]:
    """The fixed evaluation layouts, the hard-disk oracle's and the physics planner's
    answer for each (once). A task other than ObstacleNav: its evaluation seeds
    (`task_stages.task_eval_seeds`)."""
    if not cfg.is_obstacle_nav():
        from mixreplay.study.task_stages import task_eval_seeds

        return task_eval_seeds(cfg, out, console)
    record = _stage_record(out, "eval_layouts", _LAYOUT_KEYS, console)
    if record and all(isinstance(record[k], list) and len(record[k]) == cfg.eval_layouts
                      for k in _LAYOUT_KEYS):
        return record
    import numpy as np

    from mixreplay.env.core import EnvParams
    from mixreplay.env.hard_disk_oracle import plan_seeds
    from mixreplay.env.physics_planner import plan_physics
    from mixreplay.study.episodes import certificates_record
    from mixreplay.study.evaluate import eval_layout_seeds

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


def mixing_inputs(cfg: StudyConfig, demos: DatasetRef, exploration: DatasetRef,
                  data_seed: int) -> dict[str, Any]:
    """What decides a study's mixed buffers (besides p): equal inputs, equal buffers."""
    return {"demos_digest": demos.digest, "exploration_digest": exploration.digest,
            "buffer_size": cfg.buffer_size, "data_seed": data_seed,
            "exhausted": cfg.exhausted, "demo_budget": cfg.demo_budget}


def shared_mixed_dir(out: Path, cfg: StudyConfig, demos: DatasetRef, exploration: DatasetRef,
                     data_seed: int) -> Path:
    """The folder of the mixed buffers drawn from these inputs (a study with variants:
    shared by every variant with the same inputs)."""
    import hashlib
    import json

    key = json.dumps(mixing_inputs(cfg, demos, exploration, data_seed), sort_keys=True)
    return out / "mixed" / ("m" + hashlib.sha256(key.encode()).hexdigest()[:12])


def _mixture_on_disk(path: Path, cfg: StudyConfig, demos: DatasetRef,
                     exploration: DatasetRef, data_seed: int) -> bool:
    """True if the mixed buffer at `path` is saved, intact and drawn with these settings
    (a damaged one is reported and drawn again)."""
    manifest_path = path.with_suffix(".json")
    if not manifest_path.exists():
        return False
    from safetensors.numpy import load_file

    from mixreplay.fileio import read_json

    try:
        manifest = read_json(manifest_path, "mixed buffer manifest", error=StudyError)
        try:
            sources = manifest["sources"]
            # With a budget the manifest's source is the budgeted part of the dataset.
            demos_digest = (sources["demonstrations"]["digest"] if cfg.demo_budget is None
                            else manifest.get("demos_dataset_digest"))
            same = (demos_digest == demos.digest
                    and sources["self_exploration"]["digest"] == exploration.digest
                    and manifest["size"] == cfg.buffer_size
                    and manifest.get("data_seed") == data_seed
                    and manifest.get("exhausted") == cfg.exhausted
                    and manifest.get("demo_budget") == cfg.demo_budget)
        except (KeyError, TypeError, AttributeError):
            raise StudyError(f"{manifest_path}: mixed buffer manifest: not the expected "
                             "record") from None
        if same:
            try:
                tensors = load_file(str(path))
                ok = all(tensors[k].shape == (cfg.buffer_size,)
                         for k in ("slot_source", "slot_index"))
            except Exception as e:  # noqa: BLE001 (safetensors raises several types)
                raise StudyError(f"{path}: unreadable mixed buffer ({e})") from None
            if not ok:
                raise StudyError(f"{path}: mixed buffer: slot arrays of the wrong size")
        return same
    except StudyError as e:
        from rich.console import Console

        Console(stderr=True).print(f"[yellow]{escape(str(e))}[/]; drawing it again",
                                   highlight=False, soft_wrap=True)
        return False


def mixed_seed(cfg: StudyConfig, data_seed: int) -> int | None:
    """The data seed naming a mixed buffer's folder: None with shared data."""
    return None if cfg.data_seeds == "shared" else data_seed


def budgeted_source(cfg: StudyConfig, demos: SourceDataset) -> Any:
    """The demonstrations the mixture may draw from (cfg.demo_budget of them)."""
    from mixreplay.data.mixing import MixingError, budgeted

    try:
        return budgeted(demos.load(), cfg.demo_budget)
    except MixingError as e:
        raise StudyError(f"{demos.ref.dataset_id}: {e} (option --demo-budget)") from None


def stage_mixing(cfg: StudyConfig, out: Path, demos: SourceDataset,
                 exploration: SourceDataset, data_seed: int | None = None,
                 folder: Path | None = None) -> None:
    """One mixed buffer (slot map) per ratio, drawn once with the data seed, in `folder`
    (default: the run folder's own, `mixed_path`); none unless mixing is 'buffer'."""
    if not cfg.uses_mixed_buffer():
        return
    import jax

    from mixreplay.data.mixing import MixingError, mix_buffers, save_mixed, transitions_digest

    seed = cfg.data_seed if data_seed is None else data_seed
    # The same key for every ratio: nested buffers (see data.mixing).
    key = jax.random.fold_in(jax.random.PRNGKey(seed), 2)
    extra: dict[str, Any] = {"data_seed": seed, "exhausted": cfg.exhausted}
    if cfg.demo_budget is not None:
        extra.update(demo_budget=cfg.demo_budget, demos_dataset_digest=demos.ref.digest)
    source = source_digest = None  # made once, when the first ratio needs drawing
    for p in cfg.ratios:
        path = (mixed_file(folder, p) if folder is not None
                else mixed_path(out, p, mixed_seed(cfg, seed)))
        if _mixture_on_disk(path, cfg, demos.ref, exploration.ref, seed):
            continue
        if source is None:
            if cfg.demo_budget is None:
                source, source_digest = demos.load(), demos.ref.digest
            else:
                source = budgeted_source(cfg, demos)
                source_digest = transitions_digest(source)
        try:
            mixed = mix_buffers(key, source, exploration.load(), p, cfg.buffer_size,
                                exhausted=cfg.exhausted,
                                exhausted_demos="cycle" if cfg.demo_budget else None)
        except MixingError as e:
            raise StudyError(f"mixing p={p}: {e} (options: --buffer-size, --exhausted cycle)"
                             ) from None
        save_mixed(path, mixed, demos_id=demos.ref.dataset_id, demos_digest=source_digest,
                   exploration_id=exploration.ref.dataset_id,
                   exploration_digest=exploration.ref.digest, extra=extra)
