"""The study, end to end: every stage, then every (p, seed) cell, then the report.

- `run_study(cfg, out, *, console=None, make_report=True, show_progress=True) -> Path`:
  every stage (`study.setup_stages`), the sweep, the report, reusing what is on disk.
- `cell_jobs(cfg, out, demos, exploration, layouts) -> list[CellJob]` and
  `run_cells(jobs, backend, *, console=None, show_progress=True, data=None)`: the
  sweep alone, given the stages before it.

Where the rest lives: the run folder's layout and records in `study.run_folder`, one
cell's training in `study.cell`, the backends in `study.backends`, the progress display
in `study.progress`, the report in `study.report` (the map of every stage: the
`mixreplay.study` package docstring). Imports point one way: cli -> runner -> backends /
setup_stages / setup_process / report -> cell -> run_folder -> data, agent, env.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Any

from mixreplay.fileio import locked, read_json, write_json
from mixreplay.study.backends import Backend, make_backend
from mixreplay.study.backends.pinned_workers import set_numerics_env
from mixreplay.study.cell import train_cell
from mixreplay.study.config import StudyConfig
from mixreplay.study.preflight import check_memory, check_output_dir, check_study_inputs
from mixreplay.study.progress import SweepProgress
from mixreplay.study.run_folder import (
    LOCK_FILE,
    RESULT_FILE,
    STUDY_FILE,
    TIMING_FILE,
    VARIANTS_DIR,
    CellData,
    CellJob,
    DatasetRef,
    StudyError,
    cell_finished,
    check_finished_cells,
    read_result,
    stage_path,
    variant_path,
)
from mixreplay.study.setup_process import start_side_stages
from mixreplay.study.setup_stages import (
    budgeted_source,
    check_run_folder,
    mixed_seed,
    stage_demos,
    stage_eval_layouts,
    stage_exploration,
    stage_mixing,
)
from mixreplay.study.stage_records import SourceDataset
from mixreplay.study.variants import Variant

__all__ = ["RESULT_FILE", "StudyError", "cell_jobs", "run_cells", "run_study"]


def cell_jobs(cfg: StudyConfig, out: Path, demos: DatasetRef | dict[int, DatasetRef],
              exploration: DatasetRef | dict[int, DatasetRef],
              layouts: dict[str, Any], mixed_dirs: dict[int, Path] | None = None,
              label: str | None = None) -> list[CellJob]:
    """One job per (p, seed) of the config. With per-seed data, `demos` and
    `exploration` map each data seed to its dataset. `mixed_dirs`: the folder of the
    mixed buffers of each data seed (default: the run folder's own); `label` prefixes
    the cells' names in progress displays (a variant's name)."""
    conf = cfg.to_dict()
    jobs = []
    for p, seed in cfg.cells():
        ds = cfg.data_seed_of(seed)
        job = CellJob(
            str(out), p, seed, conf, demos[ds] if isinstance(demos, dict) else demos,
            exploration[ds] if isinstance(exploration, dict) else exploration,
            tuple(layouts["seeds"]), tuple(layouts["solvable"]), tuple(layouts["min_steps"]),
            mixed_seed(cfg, ds), _optional_tuple(layouts["physics_solved"]),
            _optional_tuple(layouts["physics_steps"]))
        if mixed_dirs is not None or label is not None:
            job = dataclasses.replace(
                job, mixed_dir=None if mixed_dirs is None else str(mixed_dirs[ds]),
                label=None if label is None else f"{label}/{job.name}")
        jobs.append(job)
    return jobs


def _optional_tuple(values: list[Any] | None) -> tuple[Any, ...] | None:
    """A layouts record's per-layout list as a tuple (None: not recorded, e.g. the
    planner's verdicts of a task that has no planner)."""
    return None if values is None else tuple(values)


def run_cells(jobs: list[CellJob], backend: Backend, *, console: Any = None,
              show_progress: bool = True, data: CellData | None = None
              ) -> list[dict[str, Any]]:
    """Run every job not yet finished, with one progress display for the whole sweep."""
    from rich.console import Console

    if not jobs:
        return []
    todo = [j for j in jobs if not cell_finished(j)]
    episodes = StudyConfig.from_dict(jobs[0].config).episodes  # variants share it
    display = SweepProgress(jobs, len(jobs) - len(todo), episodes,
                            console=console or Console(stderr=True), enabled=show_progress,
                            labels=[j.label or j.name for j in todo])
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
    if cfg.uses_mixed_buffer():
        source = budgeted_source(cfg, demos)
        for job in sorted({j.p: j for j in jobs}.values(), key=lambda j: j.p):
            data.mixed[job.p] = load_mixed(job.mixed_file, source, data.exploration)
    return data


def check_provenance(out: Path, console: Any, reuse_changed: bool) -> dict[str, Any]:
    """The study.json record for this run: refuse (or, with `reuse_changed`, warn)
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
              reuse_changed: bool = False, variants: list[Variant] | None = None) -> Path:
    """Every stage of the study into `out`, reusing the stages already there (if it was
    made by other code, libraries or CPU: only with `reuse_changed`). With `variants`
    (`study.variants`), each runs the (p, seed) grid in `variants/NAME/`, sharing the
    stages it can."""
    from rich.console import Console

    console = console or Console(stderr=True)
    out = Path(out)
    set_numerics_env()
    for c in [cfg, *(v.cfg for v in variants or [])]:
        check_memory(c)  # before the run folder is made
    check_output_dir(out, "--out")
    with locked(out / LOCK_FILE, f"--out {out}: the run folder is in use by another "
                f"`mixreplay study` (wait for it to end, or use another --out)", error=StudyError):
        if variants:
            return _run_variants_locked(cfg, variants, out, console, make_report,
                                        show_progress, reuse_changed)
        return _run_study_locked(cfg, out, console, make_report, show_progress,
                                 reuse_changed)


def _run_study_locked(cfg: StudyConfig, out: Path, console: Any, make_report: bool,
                      show_progress: bool, reuse_changed: bool) -> Path:
    # Every check first: study.json records only settings that passed them.
    if (out / VARIANTS_DIR).exists():
        raise StudyError(f"{out} holds a study with variants ({out / VARIANTS_DIR}); run it "
                         "with its --variants (or [[variant]] tables), or use another --out")
    check_run_folder(cfg, out)
    check_finished_cells(cfg, out)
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
    _write_timing(out, started, setup_done, len(pending), console)
    if make_report:
        from mixreplay.study.report import write_report

        console.print(f"report: {write_report(out)}")
    return out


def _check_variant_folders(out: Path, variants: list[Variant]) -> None:
    """Refuse a variant whose folder holds results of other settings (before anything
    runs); a run folder without variants is not turned into one."""
    if (out / STUDY_FILE).exists() and not (out / VARIANTS_DIR).exists() and any(
            (out / "cells").glob("*/result.json")):
        raise StudyError(f"{out} holds a study without variants; run the variants in another "
                         "--out folder")
    for v in variants:
        try:
            check_run_folder(v.cfg, variant_path(out, v.name))
        except StudyError as e:
            raise StudyError(f"variant {v.name!r}: {e}") from None
        check_finished_cells(v.cfg, variant_path(out, v.name))


def _copy_stage(out: Path, vdir: Path, name: str, as_name: str) -> None:
    """A copy of a shared stage's record in a variant's folder (its report reads it)."""
    record = read_json(stage_path(out, name), f"stage {name}", error=StudyError)
    write_json(stage_path(vdir, as_name), {**record, "shared_record": name})


def _ensure_quality(out: Path, name: str, source: SourceDataset) -> None:
    """Add the demonstrations' quality (`setup_stages.demo_quality`) to their stage record."""
    from mixreplay.study.setup_stages import demo_quality

    path = stage_path(out, name)
    record = read_json(path, f"stage {name}", error=StudyError)
    if "quality" not in record:
        write_json(path, {**record, "quality": demo_quality(source.load())})


def _run_variants_locked(cfg: StudyConfig, variants: list[Variant], out: Path, console: Any,
                         make_report: bool, show_progress: bool, reuse_changed: bool) -> Path:
    """The study with variants: shared stages at the top of `out`, each variant's cells
    in variants/NAME/ (layout: study.run_folder)."""
    from mixreplay.study.setup_stages import demos_stage_base, shared_mixed_dir, stage_name

    check_run_folder(cfg, out)
    _check_variant_folders(out, variants)
    mismatched = check_study_inputs(cfg, out)
    mismatch_of = {v.name: check_study_inputs(v.cfg, out) for v in variants}
    for found in mismatch_of.values():
        mismatched.update(found)
    study_record = check_provenance(out, console, reuse_changed)
    backend = make_backend(cfg.backend, address=cfg.address, workers=cfg.workers)
    out.mkdir(parents=True, exist_ok=True)
    old_variants = []
    if (out / STUDY_FILE).exists():
        old_variants = read_json(out / STUDY_FILE, "study config",
                                 error=StudyError).get("variants") or []
    listed = {v.name: v.to_dict() for v in variants}
    kept = [d for d in old_variants if isinstance(d, dict) and d.get("name") not in listed]
    write_json(out / STUDY_FILE, {**study_record, "config": cfg.to_dict(),
                                  "variants": [*kept, *listed.values()],
                                  "source_mismatch": mismatched})
    started = time.time()
    explorations = {ds: stage_exploration(cfg, out, console, ds) for ds in cfg.data_seed_list()}
    layouts = stage_eval_layouts(cfg, out, console)
    jobs_of: dict[str, list[CellJob]] = {}
    demos_of: dict[str, SourceDataset] = {}
    demo_cache: dict[str, SourceDataset] = {}
    for v in variants:
        vdir = variant_path(out, v.name)
        vdir.mkdir(parents=True, exist_ok=True)
        write_json(vdir / STUDY_FILE, {**study_record, "config": v.cfg.to_dict(),
                                       "variant": v.to_dict(), "parent": "../..",
                                       "source_mismatch": mismatch_of[v.name]})
        demo_refs, mixed_dirs = {}, {}
        for ds in cfg.data_seed_list():
            name = stage_name(v.cfg, demos_stage_base(v.cfg, cfg), ds)
            if name not in demo_cache:
                demo_cache[name] = stage_demos(v.cfg, out, console, ds, base=cfg)
                _ensure_quality(out, name, demo_cache[name])
            demos = demo_cache[name]
            demo_refs[ds] = demos.ref
            mixed_dirs[ds] = shared_mixed_dir(out, v.cfg, demos.ref, explorations[ds].ref, ds)
            if v.same_as is None:
                stage_mixing(v.cfg, out, demos, explorations[ds], ds, folder=mixed_dirs[ds])
            suffix = "" if cfg.data_seeds == "shared" else f"-d{ds}"
            _copy_stage(out, vdir, name, f"demos{suffix}")
            _copy_stage(out, vdir, stage_name(cfg, "exploration", ds), f"exploration{suffix}")
            demos_of[v.name] = demos
        _copy_stage(out, vdir, "eval_layouts", "eval_layouts")
        if v.same_as is None:
            jobs_of[v.name] = cell_jobs(v.cfg, vdir, demo_refs,
                                        {d: s.ref for d, s in explorations.items()}, layouts,
                                        mixed_dirs, label=v.name)
        else:
            console.print(f"variant [bold]{v.name}[/]: the same settings as {v.same_as!r}; "
                          "its results are that variant's")
    jobs = [j for js in jobs_of.values() for j in js]
    todo = [j for j in jobs if not cell_finished(j)]
    twin_of = identical_cells(jobs, {s.ref.digest: s for s in demo_cache.values()},
                              explorations) if todo else {}
    twins = {i: jobs[k] for i, k in twin_of.items() if jobs[i] in todo}
    for s in [*demo_cache.values(), *explorations.values()]:
        s.transitions = None  # local workers load their own copies
    if twins:
        console.print(f"{len(twins)} cells compute exactly what another cell computes "
                      "(the same settings and replay buffer content, or at another p with a "
                      "mixing that does not use p): run once, copied")
    console.print(f"[bold]training[/]: {len(jobs)} cells ({len(jobs_of)} variants x "
                  f"{len(cfg.ratios)} ratios x {cfg.seeds} seeds) x {cfg.episodes} episodes, "
                  f"backend {backend.name}")
    setup_done = time.time()
    pending = [j for i, j in enumerate(jobs) if j in todo and i not in twins]
    copies = [(jobs[i], twin) for i, twin in twins.items()]
    jobs_of = {n: [j for j in js if j in pending] for n, js in jobs_of.items()}
    if backend.shares_data:  # one map per variant: its own data in memory
        if cfg.data_seeds != "shared":
            raise StudyError("--backend ray: a study with variants needs data_seeds = "
                             "'shared'")
        first = cfg.data_seed_list()[0]
        for name, vjobs in jobs_of.items():
            v = next(v for v in variants if v.name == name)
            data = (shared_data(v.cfg, out, vjobs, demos_of[name], explorations[first])
                    if vjobs else None)
            run_cells(vjobs, backend, console=console, show_progress=show_progress, data=data)
    else:
        run_cells(pending, backend, console=console, show_progress=show_progress)
    for job, twin in copies:
        copy_identical_cell(job, twin)
    _write_timing(out, started, setup_done, len(pending), console)
    if make_report:
        from mixreplay.study.report import write_report

        console.print(f"report: {write_report(out)}")
    return out


def _write_timing(out: Path, started: float, setup_done: float, cells_run: int,
                  console: Any) -> None:
    """Add this run's wall clock (set-up, cells) to timing.json and print it."""
    timing_path = out / TIMING_FILE
    timing = read_json(timing_path, "timing", error=StudyError) if timing_path.exists() else {}
    now = time.time()
    timing[time.strftime("%Y-%m-%dT%H:%M:%S")] = {
        "total_seconds": now - started, "setup_seconds": setup_done - started,
        "cells_seconds": now - setup_done, "cells_run": cells_run}
    write_json(timing_path, timing)
    console.print(f"wall clock: set-up {setup_done - started:.0f} s, {cells_run} cells "
                  f"{now - setup_done:.0f} s")


SAME_CELL_KEY = "same_cell_as"
"""result.json key of a variant's cell copied from an identical cell of another variant."""


def _content_key(job: CellJob, cfg: StudyConfig, buffer_digest: str,
                 drop: tuple[str, ...] | None = None) -> str:
    """What decides a fixed-buffer cell's result: its settings except how the buffer was
    made (datasets, demonstrator, budget, alignment), plus the buffer's content digest;
    with `drop`, its settings except those keys."""
    import hashlib
    import json

    fp = dict(job.fingerprint())
    for k in drop if drop is not None else (
            "demos_digest", "exploration_digest", "demonstrator", "demo_budget",
            "alignment", "exhausted", "buffer_size", "data_seed"):
        fp.pop(k, None)
    return hashlib.sha256(json.dumps([fp, buffer_digest], sort_keys=True).encode()
                          ).hexdigest()


def identical_cells(jobs: list[CellJob], sources: dict[str, SourceDataset],
                    explorations: dict[int, SourceDataset]) -> dict[int, int]:
    """{index of a job: index of an earlier job whose cell computes exactly the same}:
    the same settings and a replay buffer of the same content (e.g. p=0 under every
    demonstrator, or p=1 under alignments that leave keyboard demonstrations as they
    are). Only for mixed-buffer cells (mixing 'buffer'). `sources`: the
    demonstrations by DatasetRef digest."""
    from mixreplay.data.alignment import align
    from mixreplay.data.mixing import budgeted, load_mixed, transitions_digest
    from mixreplay.study.config import P_FREE_MIXINGS

    by_digest = {s.ref.digest: s for s in explorations.values()}
    first: dict[str, int] = {}
    twins: dict[int, int] = {}
    buffer_digests: dict[tuple[str, str], str] = {}  # (slot map, alignment) -> content
    for i, job in enumerate(jobs):
        cfg = StudyConfig.from_dict(job.config)
        if cfg.mixing_mode() in P_FREE_MIXINGS:
            # schedule and priority cells do not use their p: one run per seed
            key = _content_key(job, cfg, "", drop=("p",))
            if key in first:
                twins[i] = first[key]
            else:
                first[key] = i
            continue
        if not cfg.uses_mixed_buffer():
            continue
        which = (str(job.mixed_file), cfg.alignment)
        if which not in buffer_digests:
            demos = budgeted(sources[job.demos.digest].load(), cfg.demo_budget)
            mixed = load_mixed(job.mixed_file, demos, by_digest[job.exploration.digest].load())
            buffer_digests[which] = transitions_digest(align(mixed.transitions, cfg.alignment))
        key = _content_key(job, cfg, buffer_digests[which])
        if key in first:
            twins[i] = first[key]
        else:
            first[key] = i
    return twins


def copy_identical_cell(job: CellJob, twin: CellJob) -> None:
    """Give `job` the finished cell of `twin` (identical_cells): its files, with its own
    fingerprint and the twin named under SAME_CELL_KEY."""
    import os
    import shutil

    from mixreplay.study.run_folder import CELL_FILE

    shutil.copytree(twin.cell_dir, job.cell_dir, dirs_exist_ok=True)
    write_json(job.cell_dir / CELL_FILE, {"fingerprint": job.fingerprint()})
    result = read_result(twin.cell_dir)
    result.update(fingerprint=job.fingerprint(),
                  **{SAME_CELL_KEY: os.path.relpath(twin.cell_dir, job.cell_dir)})
    if job.p != twin.p:  # a cell whose mixing does not use p (P_FREE_MIXINGS)
        from mixreplay.fileio import read_csv, write_csv
        from mixreplay.study.run_folder import EVALUATION_CSV

        result.update(cell=job.name, p=job.p)
        rows = read_csv(job.cell_dir / EVALUATION_CSV)
        write_csv(job.cell_dir / EVALUATION_CSV, [{**r, "p": job.p} for r in rows])
    write_json(job.cell_dir / RESULT_FILE, result)
