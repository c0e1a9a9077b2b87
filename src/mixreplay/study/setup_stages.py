"""The study's stages before the cells: datasets, evaluation layouts, mixed buffers.

Each stage is done once and recorded in `stages/` (or `mixed/`) of the run folder;
run again, it reuses its record when the settings match. The dataset stages return
a `SourceDataset`: the reference the cells use, plus the transitions if the stage
loaded them, so the stages after it (and a backend that shares data) do not load
them again (`SourceDataset` and the stage records: `study.stage_records`). What a
dataset stage or the evaluation layouts are made of is the task's: ObstacleNav's in
`tasks.obstacle_nav.stages`, any other task's in `study.task_stages`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from rich.markup import escape

from mixreplay.study.config import SWEEP_FIELDS, StudyConfig
from mixreplay.study.run_folder import (
    STUDY_FILE,
    DatasetRef,
    StudyError,
    mixed_file,
    mixed_path,
    read_study_config,
)
from mixreplay.study.stage_records import SourceDataset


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
    from mixreplay.tasks.obstacle_nav.stages import nav_exploration

    return nav_exploration(cfg, out, console, seed, name)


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
    from mixreplay.tasks.obstacle_nav.stages import nav_demos

    return nav_demos(cfg, out, console, seed, name, base_name)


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


def stage_eval_layouts(cfg: StudyConfig, out: Path, console: Any = None) -> dict[str, Any]:
    """The fixed evaluation layouts, the hard-disk oracle's and the physics planner's
    answer for each (once). A task other than ObstacleNav: its evaluation seeds
    (`task_stages.task_eval_seeds`)."""
    if not cfg.is_obstacle_nav():
        from mixreplay.study.task_stages import task_eval_seeds

        return task_eval_seeds(cfg, out, console)
    from mixreplay.tasks.obstacle_nav.stages import nav_eval_layouts

    return nav_eval_layouts(cfg, out, console)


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
