"""The study's sweep: every (p, seed) cell trained, checkpointed and evaluated, resumably.

Public API:

- `run_study(cfg, out, *, console=None, make_report=True) -> Path`: every stage
  (self-exploration, demonstrations, evaluation layouts, mixing, cells, report),
  reusing what is on disk.
- `cell_jobs(cfg, out) -> list[CellJob]` and `run_cells(jobs, backend, ...)`: the
  sweep alone, given the stages before it.
- `train_cell(job, report=None, *, data=None) -> dict`: one cell, in any process; the
  unit a backend distributes. `data` (a `CellData`) may hand it the source datasets
  already in memory (a Ray object store, say); otherwise it loads them from disk.
- `make_backend(name, *, address=None, workers=0)`: 'local' (pinned processes, one
  per core, via `study.parallel.map_pinned`) or 'ray' (`study.ray_backend`, a task per cell).
- `load_results(out) -> list[dict]`: the finished cells' `result.json`, for the report.

Run folder (the results format; everything is JSON, CSV, safetensors or flax msgpack,
all written atomically, nothing pickled):

    study.json                 the StudyConfig (to_dict), package version
    stages/exploration.json    dataset id, data_dir, digest, settings of the stage
    stages/demos.json          same for the demonstrations
    stages/eval_layouts.json   evaluation layout seeds and the oracle's verdict per seed:
                               solvable, shortest path length, min_steps
    datasets/                  Minari datasets the study made (scripted demos, exploration)
    mixed/p0.2500.safetensors  slot -> (source, index) map of the mixed buffer (see
    mixed/p0.2500.json         data.mixing) and its manifest
    cells/p0.2500_s0/          one folder per cell:
        cell.json              the cell's fingerprint (settings deciding its result)
        checkpoints/ep000100.msgpack   actor and critic parameters (agent.checkpoint)
        chunks/ep000100.json   per chunk of checkpoint_every episodes: the training log
                               of its episodes and the evaluation of its checkpoint
        train_state.msgpack    the TrainState after the last finished chunk (resume);
                               removed once the cell is finished
        training.csv           one row per training episode
        evaluation.csv         one row per checkpoint
        result.json            written last: the cell is finished (see below)
        timing.json            wall-clock seconds (kept out of result.json so resumed
                               and uninterrupted runs give identical results)
    report/                    report.md, figures and tables (study.report)

`result.json`: {"cell", "p", "seed", "fingerprint" (the settings that decide the
result), "episodes", "mixed_demo_fraction", "train_demo_fraction", "evaluation": [one
dict per checkpoint: episode, checkpoint, checkpoint_sha256, success_rate (%),
mean_steps (over successes, null if none), success_rate_solvable (%, over layouts the
oracle solves), steps_over_min (mean over successes of steps / oracle min_steps),
successes, solvable_layouts], "eval_layouts": n}.
"""

from __future__ import annotations

import csv
import io
import json
import math
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mixreplay.data.mixing import write_json_atomic
from mixreplay.study.config import SWEEP_FIELDS, StudyConfig

RESULT_FILE = "result.json"
STUDY_FILE = "study.json"


class StudyError(RuntimeError):
    """The study cannot go on as asked; the message says why and what to do."""


# ----------------------------------------------------------------------------- small helpers


def cell_name(p: float, seed: int) -> str:
    """Folder name of a cell, e.g. p0.2500_s3."""
    return f"p{p:.4f}_s{seed}"


def mixed_path(out: Path, p: float) -> Path:
    """Slot map of the mixed buffer of ratio p."""
    return Path(out) / "mixed" / f"p{p:.4f}.safetensors"


def _clean(obj: Any) -> Any:
    """JSON-safe: NaN/inf -> None, NumPy scalars/arrays -> Python."""
    if isinstance(obj, dict):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_clean(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _clean(obj.tolist())
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def write_json(path: Path, obj: Any) -> Path:
    """Atomic JSON write of `obj` (NaN written as null)."""
    return write_json_atomic(path, _clean(obj))


def write_csv_atomic(path: Path, rows: list[dict[str, Any]]) -> Path:
    """Atomic CSV write of `rows` (keys of the first row are the header)."""
    buf = io.StringIO()
    if rows:
        w = csv.DictWriter(buf, fieldnames=list(rows[0]))
        w.writeheader()
        for r in rows:
            w.writerow({k: ("" if v is None else v) for k, v in _clean(r).items()})
    from mixreplay.fileio import atomic_write_bytes

    atomic_write_bytes(path, buf.getvalue().encode())
    return Path(path)


def _read_json(path: Path) -> Any:
    return json.loads(Path(path).read_text())


def _package_version() -> str:
    try:
        from importlib.metadata import version

        return version("mixreplay")
    except Exception:
        return "unknown"


# ----------------------------------------------------------------------------- cells


@dataclass(frozen=True)
class DatasetRef:
    """A Minari dataset the study reads: its id, folder and content digest."""

    dataset_id: str
    data_dir: str | None
    digest: str


@dataclass(frozen=True)
class CellJob:
    """Everything one (p, seed) cell needs, as plain picklable data."""

    run_dir: str
    p: float
    seed: int
    config: dict[str, Any]
    """StudyConfig.to_dict() of the study."""
    demos: DatasetRef
    exploration: DatasetRef
    eval_seeds: tuple[int, ...]
    eval_solvable: tuple[bool, ...]
    eval_min_steps: tuple[int, ...]

    @property
    def name(self) -> str:
        """The cell's folder name."""
        return cell_name(self.p, self.seed)

    @property
    def cell_dir(self) -> Path:
        """The cell's folder."""
        return Path(self.run_dir) / "cells" / self.name

    def fingerprint(self) -> dict[str, Any]:
        """The settings that decide this cell's result."""
        cfg = StudyConfig.from_dict(self.config)
        # The datasets enter by content digest (not by id or folder).
        return {
            **cfg.fingerprint(exclude=(*SWEEP_FIELDS, "demos", "exploration", "data_dir",
                                       "demo_transitions", "exploration_transitions")),
            "p": self.p,
            "seed": self.seed,
            "demos_digest": self.demos.digest,
            "exploration_digest": self.exploration.digest,
            "eval_seeds": list(self.eval_seeds),
        }


@dataclass
class CellData:
    """Source datasets in memory (a backend may provide them instead of the disk)."""

    demos: Any  # Transition
    exploration: Any  # Transition
    mixed: dict[float, Any] = field(default_factory=dict)  # p -> MixedBuffer


_DATA_CACHE: dict[tuple, Any] = {}


def _load_ref(ref: DatasetRef) -> Any:
    """Transitions of a dataset, cached per process (workers run many cells)."""
    key = (ref.dataset_id, ref.data_dir, ref.digest)
    if key not in _DATA_CACHE:
        from mixreplay.data.datasets import load_transitions
        from mixreplay.data.mixing import transitions_digest

        tr, _ = load_transitions(ref.dataset_id, data_dir=ref.data_dir)
        if transitions_digest(tr) != ref.digest:
            raise StudyError(
                f"dataset {ref.dataset_id!r} in {ref.data_dir}: its content changed since the "
                "study started; start a new run folder (or restore the dataset)"
            )
        _cache_put(key, tr)
    return _DATA_CACHE[key]


def _cache_put(key: tuple, tr: Any) -> None:
    while len(_DATA_CACHE) >= 2:  # keep at most one demos + exploration pair
        _DATA_CACHE.pop(next(iter(_DATA_CACHE)))
    _DATA_CACHE[key] = tr


def cell_finished(job: CellJob) -> bool:
    """True if the cell's result is on disk and was made with the same settings."""
    path = job.cell_dir / RESULT_FILE
    if not path.exists():
        return False
    try:
        return _read_json(path).get("fingerprint") == _clean(job.fingerprint())
    except (OSError, ValueError):
        return False


def _eval_metrics(success: np.ndarray, steps: np.ndarray, solvable: np.ndarray,
                  min_steps: np.ndarray) -> dict[str, Any]:
    ok = success.astype(bool)
    ratio_ok = ok & (min_steps > 0)
    return {
        "success_rate": 100.0 * float(ok.mean()),
        "mean_steps": float(steps[ok].mean()) if ok.any() else None,
        "success_rate_solvable": (100.0 * float(ok[solvable].mean())) if solvable.any() else None,
        "steps_over_min": (float((steps[ratio_ok] / min_steps[ratio_ok]).mean())
                           if ratio_ok.any() else None),
        "successes": int(ok.sum()),
        "solvable_layouts": int(solvable.sum()),
    }


def train_cell(job: CellJob, report: Callable[[Any], None] | None = None, *,
               data: CellData | None = None) -> dict[str, Any]:
    """Train, checkpoint and evaluate one cell; resume from its last chunk; return result.json.

    Deterministic: the same job gives the same result whether run in one go or
    resumed after a kill at any point.
    """
    import jax

    from mixreplay.agent.checkpoint import save_checkpoint
    from mixreplay.data.mixing import load_mixed
    from mixreplay.data.replay import buffer_from_transitions
    from mixreplay.env.core import EnvParams
    from mixreplay.study.evaluate import evaluate
    from mixreplay.study.train import (
        TrainConfig,
        init_train,
        load_train_state,
        save_train_state,
        train_episodes,
    )

    send = report or (lambda msg: None)
    if cell_finished(job):
        result = _read_json(job.cell_dir / RESULT_FILE)
        send({"cell": job.name, "episode": result["episodes"], "episodes": result["episodes"],
              "phase": "done"})
        return result
    t_start = time.time()
    cfg = StudyConfig.from_dict(job.config)
    env_params = EnvParams()
    learner_cfg = cfg.learner_config()
    fingerprint = _clean(job.fingerprint())
    cell_dir = job.cell_dir
    (cell_dir / "chunks").mkdir(parents=True, exist_ok=True)
    (cell_dir / "checkpoints").mkdir(parents=True, exist_ok=True)
    write_json(cell_dir / "cell.json", {"fingerprint": fingerprint})

    demos = data.demos if data is not None else _load_ref(job.demos)
    exploration = data.exploration if data is not None else _load_ref(job.exploration)
    demo_buffer = None
    mixed_fraction = None
    if cfg.batch_mixing == "none":
        mixed = (data.mixed.get(job.p) if data is not None else None) or load_mixed(
            mixed_path(Path(job.run_dir), job.p), demos, exploration
        )
        mixed_fraction = mixed.demo_fraction
        extra = cfg.episodes * env_params.max_steps if cfg.mode == "online" else 0
        buffer = buffer_from_transitions(mixed.transitions, len(mixed.transitions) + extra)
    else:
        buffer = buffer_from_transitions(exploration)
        demo_buffer = buffer_from_transitions(demos)

    train_cfg = TrainConfig(
        episodes=cfg.episodes,
        updates_per_episode=cfg.updates_per_episode,
        mode=cfg.mode,
        batch_mixing=cfg.batch_mixing,
        checkpoint_every=cfg.checkpoint_every,
        buffer_capacity=buffer.capacity,
    )
    # Seed s gives the same initial networks at every ratio (common random numbers).
    key = jax.random.fold_in(jax.random.PRNGKey(job.seed), 1)
    state = init_train(key, train_cfg, learner_cfg, env_params, buffer, demo_buffer, job.p)
    fixed = cfg.mode == "fixed"

    def strip(s):  # fixed buffers never change: keep them out of the saved state
        return s.replace(buffer=None, demo_buffer=None) if fixed else s

    state_path = cell_dir / "train_state.msgpack"
    if state_path.exists():
        restored = load_train_state(state_path, strip(state))
        state = restored.replace(buffer=state.buffer, demo_buffer=state.demo_buffer) if fixed \
            else restored
    done = int(state.episode)
    for ep in range(cfg.checkpoint_every, done + 1, cfg.checkpoint_every):
        if not (cell_dir / "chunks" / f"ep{ep:06d}.json").exists():
            raise StudyError(f"{cell_dir}: chunk ep{ep:06d}.json missing below the saved "
                             "training state; delete the cell folder to recompute it")
    send({"cell": job.name, "episode": done, "episodes": cfg.episodes, "phase": "train"})
    seeds = np.asarray(job.eval_seeds, np.int32)
    solvable = np.asarray(job.eval_solvable, bool)
    min_steps = np.asarray(job.eval_min_steps, np.int64)

    while done < cfg.episodes:
        state, log = train_episodes(state, cfg.checkpoint_every)
        done = int(state.episode)
        ckpt_rel = f"checkpoints/ep{done:06d}.msgpack"
        params = {"actor": state.learner.actor_params, "critic": state.learner.critic_params}
        digest = save_checkpoint(cell_dir / ckpt_rel, params, {
            "p": job.p, "seed": job.seed, "episode": done, "updates": int(state.updates),
            "learner": learner_cfg.to_dict(),
        })
        ev = evaluate(state.learner.actor_params, seeds, env_params, learner_cfg)
        success = np.asarray(ev.success, bool)
        steps = np.asarray(ev.steps, np.int64)
        metrics = _eval_metrics(success, steps, solvable, min_steps)
        log_np = {k: np.asarray(v).tolist() for k, v in log._asdict().items()}
        write_json(cell_dir / "chunks" / f"ep{done:06d}.json", {
            "episode": done, "checkpoint": ckpt_rel, "checkpoint_sha256": digest,
            "updates": int(state.updates), "eval": metrics,
            "eval_layouts": {"success": success.tolist(), "steps": steps.tolist()},
            "train_log": log_np,
        })
        save_train_state(state_path, strip(state))  # last: the chunk is complete
        send({"cell": job.name, "episode": done, "episodes": cfg.episodes, "phase": "train",
              "success_rate": metrics["success_rate"]})

    result = _finish_cell(job, cfg, fingerprint, mixed_fraction)
    write_json(cell_dir / "timing.json", {"wall_seconds_last_session": time.time() - t_start})
    if state_path.exists():
        state_path.unlink()
    send({"cell": job.name, "episode": cfg.episodes, "episodes": cfg.episodes, "phase": "done"})
    return result


def _finish_cell(job: CellJob, cfg: StudyConfig, fingerprint: dict[str, Any],
                 mixed_fraction: float | None) -> dict[str, Any]:
    cell_dir = job.cell_dir
    chunks = [_read_json(cell_dir / "chunks" / f"ep{ep:06d}.json")
              for ep in cfg.checkpoint_episodes()]
    evaluation, train_rows = [], []
    for ch in chunks:
        evaluation.append({"episode": ch["episode"], "checkpoint": ch["checkpoint"],
                           "checkpoint_sha256": ch["checkpoint_sha256"],
                           "updates": ch["updates"], **ch["eval"]})
        log = ch["train_log"]
        n = len(log["episode_return"])
        first = ch["episode"] - n + 1
        for i in range(n):
            train_rows.append({"episode": first + i, **{k: log[k][i] for k in log}})
    demo_fr = [r["demo_fraction"] for r in train_rows if r["demo_fraction"] is not None]
    write_csv_atomic(cell_dir / "training.csv", train_rows)
    write_csv_atomic(cell_dir / "evaluation.csv",
                     [{"p": job.p, "seed": job.seed, **e} for e in evaluation])
    result = {
        "cell": job.name, "p": job.p, "seed": job.seed, "fingerprint": fingerprint,
        "episodes": cfg.episodes, "eval_layouts": len(job.eval_seeds),
        "mixed_demo_fraction": mixed_fraction,
        "train_demo_fraction": float(np.mean(demo_fr)) if demo_fr else None,
        "train_success_last_100": float(np.mean([r["success"] for r in train_rows[-100:]])),
        "evaluation": evaluation,
    }
    write_json(cell_dir / RESULT_FILE, result)
    return _clean(result)


# ----------------------------------------------------------------------------- backends


class LocalBackend:
    """Cells in worker processes on this machine, one per core, each pinned (map_pinned)."""

    name = "local"

    def __init__(self, workers: int = 0):
        self.workers = workers or None

    def map(self, fn: Callable, jobs: list[CellJob],
            on_message: Callable[[int, Any], None] | None = None) -> list[Any]:
        """[fn(job, report) for job in jobs], spread over pinned worker processes."""
        from mixreplay.study.parallel import map_pinned

        return map_pinned(fn, jobs, workers=self.workers, on_message=on_message)


def make_backend(name: str, *, address: str | None = None, workers: int = 0):
    """The backend called `name`: 'local' (pinned processes) or 'ray' (study.ray_backend)."""
    if name == "local":
        if address is not None:
            raise StudyError("--address is only used with --backend ray")
        return LocalBackend(workers)
    if name == "ray":
        from mixreplay.study.ray_backend import RayBackend

        return RayBackend(address)
    raise StudyError(f"--backend {name!r}: allowed values are 'local', 'ray'")


def run_cells(jobs: list[CellJob], backend: Any, *, console: Any = None,
              show_progress: bool = True) -> list[dict[str, Any]]:
    """Run every job not yet finished, with one progress display for the whole sweep."""
    from rich.console import Console
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    console = console or Console(stderr=True)
    todo = [j for j in jobs if not cell_finished(j)]
    if not jobs:
        return []
    episodes = StudyConfig.from_dict(jobs[0].config).episodes
    total = len(jobs) * episodes
    progress = Progress(
        TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
        TextColumn("{task.fields[info]}"), TimeElapsedColumn(), TimeRemainingColumn(),
        console=console, disable=not show_progress,
    )
    with progress:
        overall = progress.add_task("sweep (episodes)", total=total,
                                    completed=(len(jobs) - len(todo)) * episodes,
                                    info=f"{len(jobs) - len(todo)}/{len(jobs)} cells done")
        tasks: dict[str, Any] = {}
        seen: dict[str, int] = {}
        finished = [len(jobs) - len(todo)]

        def on_message(index: int, msg: dict[str, Any]) -> None:
            name = msg["cell"]
            ep = int(msg["episode"])
            if name not in tasks and msg["phase"] != "done":
                tasks[name] = progress.add_task(f"  {name}", total=msg["episodes"],
                                                completed=ep, info="")
                seen[name] = ep
                progress.advance(overall, ep)
            delta = ep - seen.get(name, ep)
            seen[name] = ep
            progress.advance(overall, delta)
            if name in tasks:
                sr = msg.get("success_rate")
                progress.update(tasks[name], completed=ep,
                                info="" if sr is None else f"eval success {sr:.0f}%")
            if msg["phase"] == "done":
                finished[0] += 1
                if name in tasks:
                    progress.remove_task(tasks.pop(name))
                progress.update(overall, info=f"{finished[0]}/{len(jobs)} cells done")

        if todo:
            backend.map(train_cell, todo, on_message)
    return [_read_json(j.cell_dir / RESULT_FILE) for j in jobs]


# ----------------------------------------------------------------------------- stages


def _check_run_folder(cfg: StudyConfig, out: Path) -> None:
    """Refuse to resume a run folder made with different result-deciding settings."""
    path = out / STUDY_FILE
    if not path.exists():
        return
    try:
        old = StudyConfig.from_dict(_read_json(path)["config"])
    except Exception as e:
        raise StudyError(f"{path}: cannot read the run folder's config ({e})") from None
    a = old.fingerprint(exclude=SWEEP_FIELDS)
    b = cfg.fingerprint(exclude=SWEEP_FIELDS)
    diff = [k for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k)]
    if diff:
        detail = "; ".join(f"{k}: was {a.get(k)!r}, now {b.get(k)!r}" for k in diff)
        raise StudyError(
            f"{out} holds a study made with other settings ({detail}). Use another --out "
            "folder, or the same settings to resume it (only ratios and seeds may change)."
        )


def _stage(out: Path, name: str) -> dict[str, Any] | None:
    path = out / "stages" / f"{name}.json"
    return _read_json(path) if path.exists() else None


def _digest_of(dataset_id: str, data_dir: str | None) -> str:
    from mixreplay.data.datasets import DatasetError, load_transitions
    from mixreplay.data.mixing import transitions_digest

    try:
        tr, _ = load_transitions(dataset_id, data_dir=data_dir)
    except DatasetError as e:
        raise StudyError(str(e)) from None
    digest = transitions_digest(tr)
    _cache_put((dataset_id, data_dir, digest), tr)  # mixing reads it next: load once
    return digest


def _given_dataset(out: Path, name: str, dataset_id: str, data_dir: str | None) -> DatasetRef:
    rec = _stage(out, name)
    if rec and rec["dataset_id"] == dataset_id and rec["data_dir"] == data_dir:
        return DatasetRef(dataset_id, data_dir, rec["digest"])
    digest = _digest_of(dataset_id, data_dir)
    write_json(out / "stages" / f"{name}.json",
               {"dataset_id": dataset_id, "data_dir": data_dir, "digest": digest,
                "made_by_study": False})
    return DatasetRef(dataset_id, data_dir, digest)


def stage_exploration(cfg: StudyConfig, out: Path, console: Any) -> DatasetRef:
    """The self-exploration dataset: the given one, or collected now (once)."""
    if cfg.exploration is not None:
        return _given_dataset(out, "exploration", cfg.exploration, cfg.data_dir)
    settings = {"transitions": cfg.exploration_transitions, "seed": cfg.data_seed,
                "learner": cfg.learner_config().to_dict(),
                "updates_per_episode": cfg.updates_per_episode}
    rec = _stage(out, "exploration")
    data_dir = str(out / "datasets")
    dataset_id = f"mixreplay/study-exploration-s{cfg.data_seed}-v0"
    if rec and rec.get("settings") == _clean(settings):
        return DatasetRef(rec["dataset_id"], data_dir, rec["digest"])
    console.print(f"[bold]self-exploration[/]: collecting {cfg.exploration_transitions} "
                  "transitions with a learner trained from scratch")
    from mixreplay.study.explore import run_explore
    from mixreplay.study.train import TrainConfig

    res = run_explore(
        transitions=cfg.exploration_transitions, seed=cfg.data_seed,
        train_cfg=TrainConfig(mode="online", updates_per_episode=cfg.updates_per_episode),
        learner_cfg=cfg.learner_config(), dataset_id=dataset_id, data_dir=data_dir,
        work_dir=out / "work" / "exploration", eval_layouts=cfg.eval_layouts,
        overwrite=True, progress=True,
    )
    info = {"episodes": res.episodes, "updates": res.updates,
            "agent_sha256": res.agent_sha256, "eval_success_rate": res.success_rate,
            "eval_mean_steps": res.mean_steps, "eval_layouts": res.eval_layouts}
    console.print(f"  exploration agent: {res.episodes} episodes, {res.updates} updates; "
                  f"evaluation success {res.success_rate:.1f}%, mean steps "
                  f"{res.mean_steps:.1f}")
    digest = _digest_of(dataset_id, data_dir)
    write_json(out / "stages" / "exploration.json",
               {"dataset_id": dataset_id, "data_dir": data_dir, "digest": digest,
                "made_by_study": True, "settings": settings, "info": info})
    return DatasetRef(dataset_id, data_dir, digest)


def stage_demos(cfg: StudyConfig, out: Path, console: Any) -> DatasetRef:
    """The demonstrations: the given dataset, or the scripted demonstrator's (once)."""
    if cfg.demos is not None:
        return _given_dataset(out, "demos", cfg.demos, cfg.data_dir)
    settings = {"transitions": cfg.demo_transitions, "seed": cfg.data_seed}
    rec = _stage(out, "demos")
    data_dir = str(out / "datasets")
    dataset_id = f"mixreplay/study-scripted-s{cfg.data_seed}-v0"
    if rec and rec.get("settings") == _clean(settings):
        return DatasetRef(rec["dataset_id"], data_dir, rec["digest"])
    console.print(f"[bold]demonstrations[/]: {cfg.demo_transitions} transitions from the "
                  "scripted demonstrator")
    info = _scripted_demos(dataset_id, data_dir, cfg.demo_transitions, cfg.data_seed, console)
    digest = _digest_of(dataset_id, data_dir)
    write_json(out / "stages" / "demos.json",
               {"dataset_id": dataset_id, "data_dir": data_dir, "digest": digest,
                "made_by_study": True, "settings": settings, "info": info})
    return DatasetRef(dataset_id, data_dir, digest)


def _scripted_demos(dataset_id: str, data_dir: str, count: int, seed: int,
                    console: Any) -> dict[str, Any]:
    """Record (or finish recording) the scripted demonstrations; resumable by episode."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeRemainingColumn

    from mixreplay.data.datasets import EpisodeWriter
    from mixreplay.demos import scripted
    from mixreplay.env.core import EnvParams

    settings = scripted.DemoSettings()
    params = EnvParams()
    meta = {"demonstrator": scripted.settings_dict(settings), "seed": seed}
    with EpisodeWriter(dataset_id, source="scripted", metadata=meta, env_params=params,
                       data_dir=data_dir) as writer, Progress(
            "{task.description}", BarColumn(), MofNCompleteColumn(), TimeRemainingColumn(),
            console=console) as bar:
        task = bar.add_task("scripted demonstrations", total=count,
                            completed=min(writer.num_steps, count))
        scripted.generate(writer, count, seed, settings, params,
                          progress=lambda n: bar.advance(task, n))
        return {"transitions": writer.num_steps, "episodes": writer.num_episodes,
                "settings": scripted.settings_dict(settings)}


def stage_eval_layouts(cfg: StudyConfig, out: Path) -> dict[str, Any]:
    """The fixed evaluation layouts and the oracle's answer for each (once)."""
    rec = _stage(out, "eval_layouts")
    if rec and len(rec["seeds"]) == cfg.eval_layouts:
        return rec
    from mixreplay.env.core import EnvParams
    from mixreplay.env.oracle import plan_seeds
    from mixreplay.study.evaluate import eval_layout_seeds

    seeds = [int(s) for s in eval_layout_seeds(cfg.eval_layouts)]
    plans = plan_seeds(seeds, EnvParams())
    rec = {"seeds": seeds, "solvable": [bool(p.solvable) for p in plans],
           "length": [float(p.length) for p in plans],
           "min_steps": [int(p.min_steps) for p in plans]}
    write_json(out / "stages" / "eval_layouts.json", rec)
    return _read_json(out / "stages" / "eval_layouts.json")


def stage_mixing(cfg: StudyConfig, out: Path, demos: DatasetRef,
                 exploration: DatasetRef) -> None:
    """One mixed buffer (slot map) per ratio, drawn once with the data seed."""
    if cfg.batch_mixing != "none":
        return
    import jax

    from mixreplay.data.mixing import MixingError, mix_buffers, save_mixed

    # The same key for every ratio: nested buffers (see data.mixing).
    key = jax.random.fold_in(jax.random.PRNGKey(cfg.data_seed), 2)
    demo_tr = exploration_tr = None
    for p in cfg.ratios:
        path = mixed_path(out, p)
        manifest = path.with_suffix(".json")
        if manifest.exists():
            m = _read_json(manifest)
            if (m["sources"]["demonstrations"]["digest"] == demos.digest
                    and m["sources"]["self_exploration"]["digest"] == exploration.digest
                    and m["size"] == cfg.buffer_size and m.get("data_seed") == cfg.data_seed
                    and m.get("exhausted") == cfg.exhausted):
                continue
        if demo_tr is None:
            demo_tr, exploration_tr = _load_ref(demos), _load_ref(exploration)
        try:
            mixed = mix_buffers(key, demo_tr, exploration_tr, p, cfg.buffer_size,
                                exhausted=cfg.exhausted)
        except MixingError as e:
            raise StudyError(f"mixing p={p}: {e} (options: --buffer-size, --exhausted cycle)"
                             ) from None
        save_mixed(path, mixed, demos_id=demos.dataset_id, demos_digest=demos.digest,
                   exploration_id=exploration.dataset_id,
                   exploration_digest=exploration.digest,
                   extra={"data_seed": cfg.data_seed, "exhausted": cfg.exhausted})


def cell_jobs(cfg: StudyConfig, out: Path, demos: DatasetRef, exploration: DatasetRef,
              layouts: dict[str, Any]) -> list[CellJob]:
    """One job per (p, seed) of the config."""
    conf = cfg.to_dict()
    return [
        CellJob(str(out), p, seed, conf, demos, exploration, tuple(layouts["seeds"]),
                tuple(layouts["solvable"]), tuple(layouts["min_steps"]))
        for p, seed in cfg.cells()
    ]


def run_study(cfg: StudyConfig, out: str | Path, *, console: Any = None,
              make_report: bool = True, show_progress: bool = True) -> Path:
    """Every stage of the study into `out`, reusing the stages already there."""
    from rich.console import Console

    console = console or Console(stderr=True)
    out = Path(out)
    _check_run_folder(cfg, out)
    backend = make_backend(cfg.backend, address=cfg.address, workers=cfg.workers)
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / STUDY_FILE, {"config": cfg.to_dict(), "package_version": _package_version()})
    t0 = time.time()
    exploration = stage_exploration(cfg, out, console)
    demos = stage_demos(cfg, out, console)
    layouts = stage_eval_layouts(cfg, out)
    stage_mixing(cfg, out, demos, exploration)
    _DATA_CACHE.clear()
    jobs = cell_jobs(cfg, out, demos, exploration, layouts)
    console.print(f"[bold]training[/]: {len(jobs)} cells ({len(cfg.ratios)} ratios x "
                  f"{cfg.seeds} seeds) x {cfg.episodes} episodes, backend {backend.name}")
    run_cells(jobs, backend, console=console, show_progress=show_progress)
    timing = _read_json(out / "timing.json") if (out / "timing.json").exists() else {}
    timing[time.strftime("%Y-%m-%dT%H:%M:%S")] = time.time() - t0
    write_json(out / "timing.json", timing)
    if make_report:
        from mixreplay.study.report import write_report

        path = write_report(out)
        console.print(f"report: {path}")
    return out


def load_results(out: str | Path) -> list[dict[str, Any]]:
    """result.json of every finished cell of the study's config, ratio-major."""
    out = Path(out)
    path = out / STUDY_FILE
    if not path.exists():
        raise StudyError(f"{out}: not a study run folder ({STUDY_FILE} missing)")
    cfg = StudyConfig.from_dict(_read_json(path)["config"])
    results = []
    for p, seed in cfg.cells():
        f = out / "cells" / cell_name(p, seed) / RESULT_FILE
        if f.exists():
            results.append(_read_json(f))
    return results


def remove_cell(out: str | Path, p: float, seed: int) -> None:
    """Delete one cell's folder (to recompute it)."""
    shutil.rmtree(Path(out) / "cells" / cell_name(p, seed), ignore_errors=True)

