"""The study's run folder: its layout, file names, records, and reading its results.

The leaf of `mixreplay.study`: every other study module reads and writes the run
folder through these names; this module imports none of them but `study.config` and
`study.metrics` (the one definition of the metrics, with which `check_cell` recomputes
a finished cell's figures from its per-layout outcomes).

Layout (everything is JSON, CSV, safetensors or flax msgpack, all written
atomically through `mixreplay.fileio`, nothing pickled):

    .lock                      locked (flock) while a `mixreplay study` runs on the folder
    study.json                 the StudyConfig (to_dict), package version, provenance (source
                               digest and files, library versions, machine: study.provenance)
                               and the provenance of earlier runs it differed from;
                               source_mismatch: {role: source} of datasets allowed by
                               --allow-source-mismatch (written once the inputs pass)
    timing.json                per `mixreplay study` run: total, set-up (stages) and
                               cells wall-clock seconds, cells run
    stages/exploration.json    dataset id, data_dir, digest, settings of the stage
    stages/demos.json          same for the demonstrations
    stages/eval_layouts.json   evaluation layout seeds, the hard-disk oracle's verdict per
                               seed (solvable, shortest path length, min_steps) and the
                               physics planner's (physics_solved, physics_steps: 0 where
                               none was found, physics_lower_bound: proven steps bound)
    stages/eval_layouts_certificates.json   the physics planner's certificates of those
                               layouts: action ids and positions per layout (the report's
                               gallery draws them; written with eval_layouts.json, absent
                               in run folders of older versions)
    datasets/                  Minari datasets the study made (scripted demos, exploration)
    work/exploration/          resumable state of the self-exploration stage
    mixed/p0.2500.safetensors  slot -> (source, index) map of the mixed buffer (see
    mixed/p0.2500.json         data.mixing) and its manifest (per-seed data: mixed/dS/,
                               and stages/exploration-dS.json, stages/demos-dS.json)
    cells/p0.2500_s0/          one folder per cell:
        cell.json              the cell's fingerprint (settings deciding its result)
        checkpoints/ep000100.msgpack   actor and critic parameters (agent.checkpoint)
        chunks/ep000100.json   per chunk of eval_every episodes: the training log of its
                               episodes ("train_log"), the evaluation metrics of its
                               state by both policies ("eval": deterministic,
                               "eval_sampled": Gumbel-softmax sample) and the per-layout
                               outcomes they are computed from ("eval_layouts": "success"
                               and "steps", one entry per seed of stages/eval_layouts.json,
                               in order); "checkpoint" is null between checkpoints
        train_state.msgpack    the TrainState after the last finished chunk (resume);
                               removed once the cell is finished
        training.csv           one row per training episode
        evaluation.csv         one row per checkpoint
        episodes.safetensors   ObstacleNav: the evaluation episodes replayed at every
                               checkpoint with the headline policy, each outcome
                               classified (tasks.obstacle_nav.episodes.write_cell_episodes; the
                               report's section reads it)
        result.json            written last: the cell is finished (see below)
        timing.json            wall-clock seconds (kept out of result.json so resumed
                               and uninterrupted runs give identical results)
    report/                    report.md, figures and tables (study.report)

A study with variants (`study.variants`) keeps the shared stages at the top (study.json
then also lists the variants: "variants": [{name, overrides, axes, same_as}]):

    stages/exploration.json    the self-exploration every variant uses
    stages/eval_layouts.json   the evaluation layouts every variant uses
    stages/demos.json          the path follower's demonstrations; other demonstrators'
    stages/demos-expert.json   as demos-NAME (demos-NAME-nN with other demo_transitions,
                               demos-given-HASH for a --demos dataset)
    mixed/mHASH/p0.2500.*      one folder per set of mixing inputs (demonstrations,
                               self-exploration, buffer size, data seed, exhausted,
                               demo_budget; listed in each manifest), shared by every
                               variant drawing from the same inputs
    variants/NAME/             one per variant, a run folder of its own (study.json with
                               the variant's config and "variant", stages/ copies of the
                               records it used, cells/, report/); a variant whose settings
                               equal an earlier one's (same_as) has no cells of its own
    report/                    the cross-variant report (study.report.write_variants_report)

`result.json`: {"cell", "p", "seed", "fingerprint" (the settings that decide the
result), "episodes", "mixed_demo_fraction", "train_demo_fraction",
"train_success_last_100", "evaluation": [one dict per checkpoint: episode,
checkpoint, checkpoint_sha256 (null between checkpoints), updates, the metrics of
`study.metrics` of the deterministic policy and the same with the suffix `_sampled` for
the Gumbel-softmax sample], "eval_layouts": n}.
A metric with no value (e.g. mean steps when no layout was solved) is null.
"""

from __future__ import annotations

import csv
import math
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mixreplay.errors import MixreplayError
from mixreplay.fileio import read_json, to_json_safe
from mixreplay.study.config import SWEEP_FIELDS, StudyConfig, ratio_tag

STUDY_FILE = "study.json"
LOCK_FILE = ".lock"
TIMING_FILE = "timing.json"
RESULT_FILE = "result.json"
CELL_FILE = "cell.json"
TRAIN_STATE_FILE = "train_state.msgpack"
TRAINING_CSV = "training.csv"
EVALUATION_CSV = "evaluation.csv"
STAGE_NAMES = ("exploration", "demos", "eval_layouts")
VARIANTS_DIR = "variants"


class StudyError(MixreplayError, RuntimeError):
    """The study cannot go on as asked; the message says why and what to do."""


# ----------------------------------------------------------------------------- paths


def cell_name(p: float, seed: int) -> str:
    """Folder name of a cell, e.g. p0.2500_s3 (`config.ratio_tag`)."""
    return f"{ratio_tag(p)}_s{seed}"


def cell_path(out: str | Path, p: float, seed: int) -> Path:
    """The folder of cell (p, seed)."""
    return Path(out) / "cells" / cell_name(p, seed)


def mixed_path(out: str | Path, p: float, data_seed: int | None = None) -> Path:
    """Slot map of the mixed buffer of ratio p (its manifest: the same name, .json);
    with per-seed data (`data_seed` given), the one drawn from that data seed's sources."""
    folder = Path(out) / "mixed"
    if data_seed is not None:
        folder = folder / f"d{data_seed}"
    return mixed_file(folder, p)


def mixed_file(folder: str | Path, p: float) -> Path:
    """The slot map of ratio p inside a folder of mixed buffers."""
    return Path(folder) / f"{ratio_tag(p)}.safetensors"


def variant_path(out: str | Path, name: str) -> Path:
    """The run folder of variant `name` inside a study's run folder."""
    return Path(out) / VARIANTS_DIR / name


def stage_path(out: str | Path, name: str) -> Path:
    """The record of stage `name` (one of STAGE_NAMES)."""
    return Path(out) / "stages" / f"{name}.json"


def certificates_path(out: str | Path) -> Path:
    """The physics planner's certificates of the evaluation layouts (written by the
    evaluation layouts stage next to its record)."""
    return Path(out) / "stages" / "eval_layouts_certificates.json"


def chunk_path(cell_dir: Path, episode: int) -> Path:
    """The record of the chunk that ends at `episode`."""
    return cell_dir / "chunks" / f"ep{episode:06d}.json"


def checkpoint_name(episode: int) -> str:
    """The checkpoint of `episode`, relative to its cell folder."""
    return f"checkpoints/ep{episode:06d}.msgpack"


# ----------------------------------------------------------------------------- records


@dataclass(frozen=True)
class DatasetRef:
    """A Minari dataset the study reads: its id, folder and content digest."""

    dataset_id: str
    data_dir: str | None
    digest: str
    kind: str = "mixreplay"
    """How it is read: 'mixreplay' (an ObstacleNav dataset, `tasks.obstacle_nav.datasets`),
    'minari' (a Minari dataset of another task) or 'transitions' (the study's own
    self-exploration of another task); `study.task_stages`."""
    env: str | None = None
    """The task the dataset is read for (kinds 'minari' and 'transitions')."""
    role: str | None = None
    """'demos' or 'exploration' (kind 'minari': the source flag its transitions get)."""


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
    mixed_seed: int | None = None
    """Per-seed data: the data seed whose sources and mixed buffer the cell uses (None:
    the shared ones)."""
    eval_physics_solved: tuple[bool, ...] | None = None
    """The physics planner's verdict per evaluation layout (None: not planned)."""
    eval_best_steps: tuple[int, ...] | None = None
    """The planner's steps per evaluation layout (0 where it found none)."""
    mixed_dir: str | None = None
    """The folder of the mixed buffers the cell reads (None: the run folder's own,
    `mixed_path`); a variant's cells read the shared ones."""
    label: str | None = None
    """The name shown in progress displays (None: the cell's name)."""

    @property
    def name(self) -> str:
        """The cell's folder name."""
        return cell_name(self.p, self.seed)

    @property
    def cell_dir(self) -> Path:
        """The cell's folder."""
        return cell_path(self.run_dir, self.p, self.seed)

    @property
    def mixed_file(self) -> Path:
        """The slot map of the mixed buffer this cell trains on."""
        if self.mixed_dir is not None:
            return mixed_file(self.mixed_dir, self.p)
        return mixed_path(self.run_dir, self.p, self.mixed_seed)

    def fingerprint(self) -> dict[str, Any]:
        """The settings that decide this cell's result (JSON types)."""
        cfg = StudyConfig.from_dict(self.config)
        # The datasets enter by content digest (not by id or folder).
        return to_json_safe({
            **cfg.fingerprint(exclude=(*SWEEP_FIELDS, "demos", "exploration", "data_dir",
                                       "demo_transitions", "exploration_transitions")),
            "p": self.p,
            "seed": self.seed,
            "demos_digest": self.demos.digest,
            "exploration_digest": self.exploration.digest,
            "eval_seeds": list(self.eval_seeds),
        })


@dataclass
class CellData:
    """Source datasets in memory (a backend may hand them to cells instead of the disk)."""

    demos: Any  # Transition
    exploration: Any  # Transition
    mixed: dict[float, Any] = field(default_factory=dict)  # p -> MixedBuffer


# ----------------------------------------------------------------------------- reading


def read_stage(out: str | Path, name: str, keys: tuple[str, ...] = ()) -> dict[str, Any] | None:
    """The record of stage `name`, or None if the stage has not run; StudyError naming
    the file if it is not a JSON object holding `keys`."""
    path = stage_path(out, name)
    if not path.exists():
        return None
    record = read_json(path, f"stage {name}", error=StudyError)
    missing = [k for k in keys if k not in record] if isinstance(record, dict) else keys
    if not isinstance(record, dict) or missing:
        raise StudyError(f"{path}: stage {name}: expected a JSON object with "
                         f"{', '.join(keys) or 'the stage record'}")
    return record


def read_study_config(out: str | Path) -> StudyConfig:
    """The StudyConfig saved in a run folder."""
    path = Path(out) / STUDY_FILE
    if not path.exists():
        raise StudyError(f"{out}: not a study run folder ({STUDY_FILE} missing)")
    try:
        return StudyConfig.from_dict(read_json(path, "study config", error=StudyError)["config"])
    except StudyError:
        raise
    except Exception as e:
        raise StudyError(f"{path}: cannot read the run folder's config ({e})") from None


def read_result(cell_dir: Path) -> dict[str, Any]:
    """The result.json of a finished cell."""
    path = cell_dir / RESULT_FILE
    result = read_json(path, "cell result", error=StudyError)
    if not isinstance(result, dict) or not isinstance(result.get("evaluation"), list):
        raise StudyError(f"{path}: cell result: expected a JSON object with an 'evaluation' "
                         "list (delete the file to recompute the cell)")
    return result


class CellMismatchError(StudyError):
    """A finished cell's files disagree with each other (one was edited or corrupted):
    its results cannot be trusted; the message names the cell folder, file and field."""


_REL_TOL = 1e-9
"""Relative difference up to which two saved floats are the same value (JSON keeps
floats exactly; the tolerance only absorbs summation order)."""


def _same(a: Any, b: Any) -> bool:
    if a is None or b is None:
        return a is None and b is None
    if isinstance(a, bool) or isinstance(b, bool):
        return a is b
    if isinstance(a, int | float) and isinstance(b, int | float):
        return math.isclose(a, b, rel_tol=_REL_TOL, abs_tol=_REL_TOL)
    return a == b


def _eval_layouts_record(run_dir: Path) -> dict[str, Any] | None:
    """stages/eval_layouts.json if readable (None: the metrics are not recomputed)."""
    try:
        return read_stage(run_dir, "eval_layouts", ("seeds", "solvable", "min_steps"))
    except StudyError:
        return None


def check_cell(cell_dir: Path, result: dict[str, Any]) -> None:
    """Raise CellMismatchError unless a finished cell's result.json agrees with the files
    it summarises: every evaluation's metrics recomputed (`study.metrics`) from its
    chunk's per-layout outcomes and stages/eval_layouts.json, the chunk's own metrics,
    its checkpoint and updates, the training figures from the chunks' training logs,
    evaluation.csv, cell.json's fingerprint and the folder's name. A result.json in a
    folder holding none of the files a cell writes (no fingerprint, cell.json, chunks/
    or evaluation.csv: not written by the study) has nothing to be checked against."""
    from mixreplay.study.metrics import eval_metrics

    fp = result.get("fingerprint")
    if not (isinstance(fp, dict) or (cell_dir / CELL_FILE).exists()
            or (cell_dir / "chunks").exists() or (cell_dir / EVALUATION_CSV).exists()):
        return

    def fail(what: str) -> None:
        raise CellMismatchError(f"{cell_dir}: {what} (the cell's files were edited or "
                                "corrupted: delete the cell folder to recompute it)")

    p, seed = result.get("p"), result.get("seed")
    named = isinstance(p, int | float) and isinstance(seed, int)
    if result.get("cell") != cell_dir.name or not named or cell_name(p, seed) != cell_dir.name:
        fail(f"result.json names cell {result.get('cell')!r} (p {result.get('p')!r}, seed "
             f"{result.get('seed')!r}), not the folder's")
    if not isinstance(fp, dict):
        fail("result.json holds no fingerprint")
    for key in ("p", "seed"):
        if not _same(fp.get(key), result.get(key)):
            fail(f"result.json: {key} is {result.get(key)!r}, its fingerprint says "
                 f"{fp.get(key)!r}")
    if (cell_dir / CELL_FILE).exists():
        started = read_json(cell_dir / CELL_FILE, "cell record", error=StudyError)
        if not isinstance(started, dict) or started.get("fingerprint") != fp:
            fail(f"result.json's fingerprint differs from {CELL_FILE}'s")
    episodes = fp.get("episodes", result.get("episodes"))
    every = fp.get("eval_every") or fp.get("checkpoint_every")
    if result.get("episodes") != episodes:
        fail(f"result.json: episodes is {result.get('episodes')!r}, its fingerprint says "
             f"{episodes!r}")
    evaluation = result["evaluation"]
    if not all(isinstance(e, dict) and isinstance(e.get("episode"), int) for e in evaluation):
        fail("result.json: an evaluation without its episode")
    got = [e["episode"] for e in evaluation]
    if isinstance(episodes, int) and isinstance(every, int) and every > 0:
        want = list(range(every, episodes + 1, every))
        if got != want:
            fail(f"result.json evaluates episodes {got}, its settings (episodes {episodes}, "
                 f"every {every}) give {want}")
    layouts = _eval_layouts_record(cell_dir.parent.parent)
    if layouts is not None:
        if "eval_seeds" in fp and fp["eval_seeds"] != layouts["seeds"]:
            fail("the evaluation layouts of result.json's fingerprint are not those of "
                 "stages/eval_layouts.json")
        if "eval_layouts" in result and result["eval_layouts"] != len(layouts["seeds"]):
            fail(f"result.json: eval_layouts is {result['eval_layouts']!r}, "
                 f"stages/eval_layouts.json has {len(layouts['seeds'])}")
    train_rows: list[dict[str, Any]] = []
    for e in evaluation:
        path = chunk_path(cell_dir, e["episode"])
        rel = f"chunks/{path.name}"
        if not path.exists():
            fail(f"{rel} is missing (result.json's evaluation at episode {e['episode']})")
        chunk = read_json(path, "chunk", error=CellMismatchError)
        if not isinstance(chunk, dict):
            fail(f"{rel}: not a chunk record")
        for key in ("episode", "checkpoint", "checkpoint_sha256", "updates"):
            if not _same(chunk.get(key), e.get(key)):
                fail(f"evaluation at episode {e['episode']}: {key} is {e.get(key)!r} in "
                     f"result.json, {chunk.get(key)!r} in {rel}")
        for suffix in ("", "_sampled"):
            stored = chunk.get(f"eval{suffix}")
            outcomes = chunk.get(f"eval_layouts{suffix}")
            in_result = {k.removesuffix(suffix): v for k, v in e.items()
                         if k.endswith(suffix) and k not in (
                             "episode", "checkpoint", "checkpoint_sha256", "updates")
                         and (suffix or not k.endswith("_sampled"))}
            if stored is None and outcomes is None and not in_result:
                continue  # a policy this cell did not evaluate
            if not isinstance(stored, dict) or not isinstance(outcomes, dict):
                fail(f"{rel}: eval{suffix} or its per-layout outcomes are missing")
            if set(stored) != set(in_result):
                fail(f"evaluation at episode {e['episode']}: result.json's metrics{suffix} "
                     f"{sorted(in_result)} are not {rel}'s {sorted(stored)}")
            if layouts is not None:
                n = len(layouts["seeds"])
                ok, steps = outcomes.get("success"), outcomes.get("steps")
                if not (isinstance(ok, list) and isinstance(steps, list)
                        and len(ok) == len(steps) == n):
                    fail(f"{rel}: eval_layouts{suffix} does not hold one outcome per "
                         f"evaluation layout ({n})")
                planned = layouts.get("physics_solved") is not None
                metrics = to_json_safe(eval_metrics(
                    np.asarray(ok, bool), np.asarray(steps, np.int64),
                    np.asarray(layouts["solvable"], bool),
                    np.asarray(layouts["min_steps"], np.int64),
                    np.asarray(layouts["physics_solved"], bool) if planned else None,
                    np.asarray(layouts["physics_steps"], np.int64) if planned else None,
                ).to_dict())
                for k, v in metrics.items():
                    if k in in_result and not _same(in_result[k], v):
                        fail(f"evaluation at episode {e['episode']}: {k}{suffix} is "
                             f"{in_result[k]!r} in result.json, {v!r} from {rel}'s "
                             "per-layout outcomes")
                    if k in stored and not _same(stored[k], v):
                        fail(f"{rel}: eval{suffix} {k} is {stored[k]!r}, {v!r} from its "
                             "per-layout outcomes")
            for k, v in in_result.items():
                if not _same(stored.get(k), v):
                    fail(f"evaluation at episode {e['episode']}: {k}{suffix} is {v!r} in "
                         f"result.json, {stored.get(k)!r} in {rel}")
        log = chunk.get("train_log")
        if isinstance(log, dict) and log:
            n = len(next(iter(log.values())))
            train_rows += [{k: log[k][i] for k in log} for i in range(n)]
    _check_train_figures(result, train_rows, fail)
    _check_evaluation_csv(cell_dir, result, fail)


def _check_train_figures(result: dict[str, Any], rows: list[dict[str, Any]], fail: Any) -> None:
    """result.json's training figures against the chunks' training logs (as
    `cell.finish_cell` computes them)."""
    if not rows:
        return
    fractions = [r.get("demo_fraction") for r in rows if r.get("demo_fraction") is not None]
    figures = {"train_success_last_100": float(np.mean([r.get("success", math.nan)
                                                        for r in rows[-100:]])),
               "train_demo_fraction": float(np.mean(fractions)) if fractions else None}
    for key, value in to_json_safe(figures).items():
        if key in result and not _same(result[key], value):
            fail(f"{key} is {result[key]!r} in result.json, {value!r} from the chunks' "
                 "training logs")


def _check_evaluation_csv(cell_dir: Path, result: dict[str, Any], fail: Any) -> None:
    """evaluation.csv against result.json's evaluation (as `fileio.write_csv` wrote it)."""
    from mixreplay.fileio import read_csv

    path = cell_dir / EVALUATION_CSV
    if not path.exists():
        fail(f"{EVALUATION_CSV} is missing")
    try:
        rows = read_csv(path)
    except (OSError, UnicodeDecodeError, csv.Error) as e:
        fail(f"{EVALUATION_CSV}: cannot read ({e})")
    want = [to_json_safe({"p": result["p"], "seed": result["seed"], **e})
            for e in result["evaluation"]]
    if len(rows) != len(want):
        fail(f"{EVALUATION_CSV} has {len(rows)} rows, result.json {len(want)} evaluations")
    for i, (row, e) in enumerate(zip(rows, want, strict=True), start=1):
        if set(row) != set(e):
            fail(f"{EVALUATION_CSV}'s columns are not result.json's evaluation fields")
        for k, v in e.items():
            if row[k] != ("" if v is None else str(v)):
                fail(f"{EVALUATION_CSV} disagrees with result.json: row {i} (episode "
                     f"{e.get('episode')}) {k} is {row[k]!r} there, {v!r} in result.json")


def read_checked_result(cell_dir: Path) -> dict[str, Any]:
    """The result.json of a finished cell, checked against its other files (`check_cell`)."""
    result = read_result(cell_dir)
    check_cell(cell_dir, result)
    return result


def check_finished_cells(cfg: StudyConfig, out: str | Path) -> None:
    """Before a study runs on `out`: CellMismatchError naming the first cell of `cfg`
    whose result.json disagrees with its files (an unreadable result.json is left to be
    recomputed, as a cell not finished)."""
    for p, seed in cfg.cells():
        cell_dir = cell_path(out, p, seed)
        if not (cell_dir / RESULT_FILE).exists():
            continue
        try:
            result = read_result(cell_dir)
        except StudyError:
            continue
        check_cell(cell_dir, result)


def cell_finished(job: CellJob) -> bool:
    """True if the cell's result is on disk and was made with the same settings."""
    path = job.cell_dir / RESULT_FILE
    if not path.exists():
        return False
    try:
        return read_result(job.cell_dir).get("fingerprint") == job.fingerprint()
    except (OSError, StudyError, AttributeError):
        return False


def load_results(out: str | Path) -> list[dict[str, Any]]:
    """result.json of every finished cell of the study's config, ratio-major, each
    checked against its other files (`check_cell`: CellMismatchError if they disagree)."""
    cfg = read_study_config(out)
    return [read_checked_result(cell_path(out, p, seed)) for p, seed in cfg.cells()
            if (cell_path(out, p, seed) / RESULT_FILE).exists()]


def remove_cell(out: str | Path, p: float, seed: int) -> None:
    """Delete one cell's folder (to recompute it)."""
    shutil.rmtree(cell_path(out, p, seed), ignore_errors=True)


def package_version() -> str:
    """The installed mixreplay version ('unknown' when run from a bare source tree)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("mixreplay")
    except PackageNotFoundError:
        return "unknown"
