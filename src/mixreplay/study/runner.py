"""The study, end to end: every stage, then every (p, seed) cell, then the report.

- `run_study(cfg, out, *, console=None, make_report=True, show_progress=True) -> Path`:
  every stage (`study.stages`), the sweep, the report, reusing what is on disk.
- `cell_jobs(cfg, out, demos, exploration, layouts) -> list[CellJob]` and
  `run_cells(jobs, backend, *, console=None, show_progress=True, data=None)`: the
  sweep alone, given the stages before it.

Where the rest lives: the run folder's layout and records in `study.run_folder`, one
cell's training in `study.cell`, the backends in `study.backends` (and
`study.ray_backend`), the progress display in `study.progress`, the report in
`study.report`. Imports point one way: cli -> runner -> backends / stages / report ->
cell -> run_folder -> data, agent, env.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from mixreplay.fileio import locked, read_json, write_json
from mixreplay.study.backends import Backend, make_backend
from mixreplay.study.cell import train_cell
from mixreplay.study.config import StudyConfig
from mixreplay.study.parallel import set_numerics_env
from mixreplay.study.preflight import check_output_dir, check_study_inputs
from mixreplay.study.progress import SweepProgress
from mixreplay.study.run_folder import (
    LOCK_FILE,
    RESULT_FILE,
    STUDY_FILE,
    TIMING_FILE,
    CellData,
    CellJob,
    DatasetRef,
    StudyError,
    cell_finished,
    mixed_path,
    read_result,
)
from mixreplay.study.side_stages import start_side_stages
from mixreplay.study.stages import (
    SourceDataset,
    check_run_folder,
    mixed_seed,
    stage_demos,
    stage_eval_layouts,
    stage_exploration,
    stage_mixing,
)

__all__ = ["RESULT_FILE", "StudyError", "cell_jobs", "run_cells", "run_study"]


def cell_jobs(cfg: StudyConfig, out: Path, demos: DatasetRef | dict[int, DatasetRef],
              exploration: DatasetRef | dict[int, DatasetRef],
              layouts: dict[str, Any]) -> list[CellJob]:
    """One job per (p, seed) of the config. With per-seed data, `demos` and
    `exploration` map each data seed to its dataset."""
    conf = cfg.to_dict()
    jobs = []
    for p, seed in cfg.cells():
        ds = cfg.data_seed_of(seed)
        jobs.append(CellJob(
            str(out), p, seed, conf, demos[ds] if isinstance(demos, dict) else demos,
            exploration[ds] if isinstance(exploration, dict) else exploration,
            tuple(layouts["seeds"]), tuple(layouts["solvable"]), tuple(layouts["min_steps"]),
            mixed_seed(cfg, ds), tuple(layouts["physics_solved"]),
            tuple(layouts["physics_steps"])))
    return jobs


def run_cells(jobs: list[CellJob], backend: Backend, *, console: Any = None,
              show_progress: bool = True, data: CellData | None = None
              ) -> list[dict[str, Any]]:
    """Run every job not yet finished, with one progress display for the whole sweep."""
    from rich.console import Console

    if not jobs:
        return []
    todo = [j for j in jobs if not cell_finished(j)]
    episodes = StudyConfig.from_dict(jobs[0].config).episodes
    display = SweepProgress(jobs, len(jobs) - len(todo), episodes,
                            console=console or Console(stderr=True), enabled=show_progress)
    with display:
        if todo:
            backend.map(train_cell, todo, display.on_message, data=data)
    return [read_result(j.cell_dir) for j in jobs]


def shared_data(cfg: StudyConfig, out: Path, jobs: list[CellJob], demos: SourceDataset,
                exploration: SourceDataset) -> CellData:
    """The datasets and the mixed buffers `jobs` read, in memory (for a backend that
    shares them)."""
    from mixreplay.data.mixing import load_mixed

    data = CellData(demos=demos.load(), exploration=exploration.load())
    if cfg.batch_mixing == "none":
        for p in sorted({j.p for j in jobs}):
            data.mixed[p] = load_mixed(mixed_path(out, p), data.demos, data.exploration)
    return data


def check_provenance(out: Path, console: Any, reuse_changed: bool) -> dict[str, Any]:
    """The study.json record for this session: refuse (or, with `reuse_changed`, warn)
    if the folder was made by other code, libraries or CPU (`study.provenance`)."""
    from mixreplay.study import provenance

    now = provenance.current()
    record = {"config": None, "package_version": now["package_version"],
              "provenance": now, "provenance_history": []}
    path = out / STUDY_FILE
    if not path.exists():
        return record
    old = read_json(path, "study config", error=StudyError)
    diffs = provenance.changes(old.get("provenance"), now)
    if not diffs:
        return {**record, "provenance_history": old.get("provenance_history", [])}
    what = "; ".join(diffs)
    if not reuse_changed:
        raise StudyError(
            f"{out} was made by other code or on another set-up ({what}). Its results would "
            "be reused as they are: pass --reuse-changed to do so, or use another --out "
            "folder to recompute everything.")
    console.print(f"[bold yellow]warning[/]: {out} was made by other code or on another "
                  f"set-up ({what}); reusing its results as asked (--reuse-changed)")
    history = [*old.get("provenance_history", []),
               *([old["provenance"]] if old.get("provenance") else [])]
    return {**record, "provenance_history": history}


def run_study(cfg: StudyConfig, out: str | Path, *, console: Any = None,
              make_report: bool = True, show_progress: bool = True,
              reuse_changed: bool = False) -> Path:
    """Every stage of the study into `out`, reusing the stages already there (if it was
    made by other code, libraries or CPU: only with `reuse_changed`)."""
    from rich.console import Console

    console = console or Console(stderr=True)
    out = Path(out)
    set_numerics_env()
    check_output_dir(out, "--out")
    with locked(out / LOCK_FILE, f"--out {out}: the run folder is in use by another "
                f"`mixreplay study` (wait for it to end, or use another --out)", error=StudyError):
        return _run_study_locked(cfg, out, console, make_report, show_progress,
                                 reuse_changed)


def _run_study_locked(cfg: StudyConfig, out: Path, console: Any, make_report: bool,
                      show_progress: bool, reuse_changed: bool) -> Path:
    # Every check first: study.json records only settings that passed them.
    check_run_folder(cfg, out)
    mismatched = check_study_inputs(cfg, out)
    study_record = check_provenance(out, console, reuse_changed)
    backend = make_backend(cfg.backend, address=cfg.address, workers=cfg.workers)
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / STUDY_FILE, {**study_record, "config": cfg.to_dict(),
                                  "source_mismatch": mismatched})
    for role, source in mismatched.items():
        console.print(f"[bold yellow]warning[/]: --{role} holds {source!r} data "
                      "(allowed by --allow-source-mismatch; the report says so)")
    started = time.time()
    explorations: dict[int, SourceDataset] = {}
    demo_sets: dict[int, SourceDataset] = {}
    # Demonstrations, layouts and the cells' compilation in a second process meanwhile.
    side = start_side_stages(cfg, out, backend.name)
    try:
        for ds in cfg.data_seed_list():
            explorations[ds] = stage_exploration(cfg, out, console, ds)
        if side.wait():
            console.print("[bold]demonstrations[/] and [bold]evaluation layouts[/]: recorded "
                          "in a second process meanwhile")
    finally:
        side.stop()
    for ds in cfg.data_seed_list():
        demo_sets[ds] = stage_demos(cfg, out, console, ds)
    layouts = stage_eval_layouts(cfg, out, console)
    for ds in cfg.data_seed_list():
        stage_mixing(cfg, out, demo_sets[ds], explorations[ds], ds)
        if cfg.data_seeds != "shared":  # free the memory before the next data seed
            explorations[ds].transitions = demo_sets[ds].transitions = None
    jobs = cell_jobs(cfg, out, {d: s.ref for d, s in demo_sets.items()},
                     {d: s.ref for d, s in explorations.items()}, layouts)
    first = cfg.data_seed_list()[0]  # the only one with shared data
    exploration, demos = explorations[first], demo_sets[first]
    console.print(f"[bold]training[/]: {len(jobs)} cells ({len(cfg.ratios)} ratios x "
                  f"{cfg.seeds} seeds) x {cfg.episodes} episodes, backend {backend.name}")
    setup_done = time.time()
    pending = [j for j in jobs if not cell_finished(j)]
    data = None
    if backend.shares_data and pending and cfg.data_seeds == "shared":
        data = shared_data(cfg, out, pending, demos, exploration)
    del demos, exploration, explorations, demo_sets  # local workers load their own copies
    run_cells(jobs, backend, console=console, show_progress=show_progress, data=data)
    timing_path = out / TIMING_FILE
    timing = read_json(timing_path, "timing", error=StudyError) if timing_path.exists() else {}
    now = time.time()
    timing[time.strftime("%Y-%m-%dT%H:%M:%S")] = {
        "total_seconds": now - started, "setup_seconds": setup_done - started,
        "cells_seconds": now - setup_done, "cells_run": len(pending)}
    write_json(timing_path, timing)
    console.print(f"wall clock: set-up {setup_done - started:.0f} s, {len(pending)} cells "
                  f"{now - setup_done:.0f} s")
    if make_report:
        from mixreplay.study.report import write_report

        console.print(f"report: {write_report(out)}")
    return out
