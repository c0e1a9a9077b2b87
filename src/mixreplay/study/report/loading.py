"""Reading a run folder: every finished cell's metrics as arrays, and what study.json says.

`collect(run_dir)` reads `study.json` and every finished cell's `result.json` (format:
`study.run_folder`), each checked against the files it summarises
(`run_folder.check_cell`: a cell whose files disagree is named and the report refuses,
`MismatchedCellError`), into {p: {metric: (seeds, checkpoints)}}; `policy_view` picks
one evaluation policy's metrics (POLICIES) under the plain metric names (METRICS).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from mixreplay.errors import MixreplayError
from mixreplay.fileio import read_json
from mixreplay.study.run_folder import STUDY_FILE, CellMismatchError, StudyError, load_results

FINAL_WINDOW = 3
"""Checkpoints averaged for a seed's final value (the last 300 episodes by default)."""
METRICS = {
    "success_rate": ("Success rate (%)", "success.png"),
    "mean_steps": ("Mean steps to the goal (successful episodes)", "steps.png"),
    "success_rate_solvable": ("Success rate over layouts the hard-disk oracle solves (%)",
                              "success_solvable.png"),
    "steps_over_min": ("Steps / hard-disk oracle lower bound (successful episodes)",
                       "steps_over_min.png"),
    "success_rate_physics": ("Success rate over layouts solvable under the physics (%)",
                             "success_physics.png"),
    "steps_over_best": ("Steps / best known (physics planner; successful episodes)",
                        "steps_over_best.png"),
}
TASK_METRICS = {"mean_return": ("Mean return", "return.png")}
"""Metrics recorded for every task but ObstacleNav (whose records predate them)."""
ALL_METRICS = {**METRICS, **TASK_METRICS}
"""Every metric a report may show: label and figure file."""
POLICIES = {"deterministic": "", "sampled": "_sampled"}
"""Evaluation policy -> suffix of its metrics in result.json and of its report files."""
NO_SUCCESS_RULE = ("a checkpoint with no success counts as the episode limit "
                   "({max_steps} steps) in mean steps (each of its episodes ran that long); "
                   "steps / bound averages the checkpoints that have a value")
"""How checkpoints without any solved layout enter the steps figures (no n/a)."""


class ReportError(MixreplayError, RuntimeError):
    """The run folder cannot be reported; the message says why."""


class MismatchedCellError(ReportError):
    """A finished cell's files disagree with each other (`run_folder.check_cell`): the
    report refuses rather than show figures it cannot trust."""


def collect(run_dir: str | Path) -> dict[str, Any]:
    """Arrays of every metric: {p: {metric: (seeds, checkpoints)}}, plus config and episodes."""
    run_dir = Path(run_dir)
    try:
        results = load_results(run_dir)
    except CellMismatchError as e:
        raise MismatchedCellError(str(e)) from None
    except StudyError as e:
        raise ReportError(str(e)) from None
    if not results:
        raise ReportError(f"{run_dir}: no finished cell yet (cells/*/result.json)")
    config = read_json(run_dir / STUDY_FILE, "study config", error=ReportError)["config"]
    ran, disagree = cells_settings(config, results)
    config = {**config, **ran}
    episodes = [e["episode"] for e in results[0]["evaluation"]]
    metrics = [*METRICS, *(m for m in TASK_METRICS
                           if all(m in e for r in results for e in r["evaluation"]))]
    by_p: dict[float, dict[str, Any]] = {}
    for r in results:
        if [e["episode"] for e in r["evaluation"]] != episodes:
            raise ReportError(f"{r['cell']}: checkpoints differ from the other cells'")
        keys = [m + suffix for m in metrics for suffix in POLICIES.values()]
        d = by_p.setdefault(float(r["p"]), {"seeds": [], **{k: [] for k in keys}})
        d["seeds"].append(r["seed"])
        for k in keys:
            d[k].append([math.nan if e.get(k) is None else float(e[k])
                         for e in r["evaluation"]])
    max_steps = _max_steps(config)
    for d in by_p.values():
        for k in list(d):
            if k != "seeds":
                d[k] = np.asarray(d[k], float)
        for suffix in POLICIES.values():  # the no-success rule (NO_SUCCESS_RULE)
            no_success = np.isnan(d["mean_steps" + suffix]) & (d["success_rate" + suffix] == 0)
            d["mean_steps" + suffix][no_success] = max_steps
    eval_every = config.get("eval_every") or config["checkpoint_every"]
    policies = [pol for pol, suffix in POLICIES.items()
                if all(("success_rate" + suffix) in e for r in results for e in r["evaluation"])]
    return {"config": config, "episodes": np.asarray(episodes, float),
            "by_p": dict(sorted(by_p.items())), "results": results,
            "cells_settings": ran, "study_json_disagrees": disagree,
            "eval_every": eval_every, "max_steps": max_steps, "policies": policies,
            "final_window": max(1, FINAL_WINDOW * config["checkpoint_every"] // eval_every)}


_PER_CELL = ("p", "seed", "demos_digest", "exploration_digest", "eval_seeds")
"""Fingerprint keys that name one cell or its data, not the study's settings."""


def cells_settings(config: dict[str, Any], results: list[dict[str, Any]]
                   ) -> tuple[dict[str, Any], list[tuple[str, Any, Any]]]:
    """What the finished cells ran, from their result.json fingerprints (the settings
    that decided their results), as study.json config fields: ({field: value}, [(field,
    study.json's value, the cells' value)] where study.json says otherwise, e.g. edited
    while the cells ran). Results without a fingerprint add nothing; ReportError if two
    cells ran with different settings."""
    from mixreplay.study.config import AXIS_DEFAULTS, TASK_DEFAULTS

    ran: dict[str, Any] = {}
    first = None
    for r in results:
        fp = r.get("fingerprint")
        if not isinstance(fp, dict):
            continue
        settings = {k: v for k, v in fp.items() if k not in _PER_CELL}
        # Left out of fingerprints at their defaults.
        for k, default in {**AXIS_DEFAULTS, **TASK_DEFAULTS}.items():
            settings.setdefault(k, default)
        if first is None:
            first, ran = r, settings
        elif settings != ran:
            differ = sorted(k for k in set(settings) | set(ran)
                            if settings.get(k) != ran.get(k))
            raise ReportError(f"cells {first['cell']} and {r['cell']} ran with different "
                              f"settings ({', '.join(differ)}); a run folder holds one "
                              "study's cells")
    disagree = []
    for k, v in sorted(ran.items()):
        said = config.get(k, {**AXIS_DEFAULTS, **TASK_DEFAULTS}.get(k))
        if isinstance(v, dict) and isinstance(said, dict):
            disagree += [(f"{k}.{sub}", said.get(sub), v[sub]) for sub in sorted(v)
                         if sub in said and said[sub] != v[sub]]
            ran[k] = {**said, **v}
        elif k in config or k in AXIS_DEFAULTS or k in TASK_DEFAULTS:
            if said != v:
                disagree.append((k, said, v))
    return ran, disagree


def _max_steps(config: dict[str, Any] | None = None) -> int:
    """The episode limit of the study's task (ObstacleNav's 25 unless `config` names
    another task or limit)."""
    from mixreplay.study.config import TASK_DEFAULTS, default_task
    from mixreplay.tasks.obstacle_nav import EnvParams

    config = config or {}
    if default_task(config):
        return int(EnvParams().max_steps)
    from mixreplay.tasks.registry import get_task

    task = get_task(config.get("env", TASK_DEFAULTS["env"]), success=config.get("success"),
                    max_steps=config.get("max_steps"))
    return int(task.spec.max_steps)


def policy_view(data: dict[str, Any], policy: str) -> dict[str, Any]:
    """`data` with the metrics of `policy` (one of POLICIES) under the plain names."""
    suffix = POLICIES[policy]
    by_p = {p: {"seeds": d["seeds"], **{m: d[m + suffix] for m in ALL_METRICS
                                        if m + suffix in d}}
            for p, d in data["by_p"].items()}
    return {**data, "by_p": by_p, "policy": policy}


def _source_mismatch(run_dir: Path) -> dict[str, str]:
    """{role: source} of the datasets --allow-source-mismatch let through (study.json)."""
    study = read_json(Path(run_dir) / STUDY_FILE, "study config", error=ReportError)
    found = study.get("source_mismatch") if isinstance(study, dict) else None
    return found if isinstance(found, dict) else {}


def study_variants(run_dir: Path) -> list[dict[str, Any]]:
    """The variants a run folder's study.json lists ([] for a one-grid study)."""
    path = Path(run_dir) / STUDY_FILE
    if not path.exists():
        return []
    study = read_json(path, "study config", error=ReportError)
    found = study.get("variants") if isinstance(study, dict) else None
    return [v for v in found if isinstance(v, dict) and "name" in v] if found else []
