"""The evaluation metrics: one definition, used by the study's cells and `explore`.

Rule for "no value" (e.g. mean steps when no layout was solved, or the solvable-only
success rate when no layout is solvable): NaN in memory (floats, arrays); null in
JSON (`mixreplay.fileio.write_json` writes NaN as null, and `study.report` reads null
back as NaN).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np


def success_rate(success: np.ndarray) -> float:
    """Percentage of layouts solved (NaN for no layouts)."""
    ok = np.asarray(success, bool)
    return 100.0 * float(ok.mean()) if ok.size else math.nan


def mean_steps(success: np.ndarray, steps: np.ndarray) -> float:
    """Mean steps to the goal over the solved layouts (NaN if none was solved)."""
    ok = np.asarray(success, bool)
    return float(np.asarray(steps)[ok].mean()) if ok.any() else math.nan


@dataclass(frozen=True)
class EvalMetrics:
    """The metrics of one evaluation (one policy on the fixed layouts)."""

    success_rate: float
    """Percentage of layouts solved."""
    mean_steps: float
    """Mean steps to the goal over the solved layouts (NaN if none)."""
    success_rate_solvable: float
    """Percentage of the layouts the oracle solves that were solved (NaN if none is)."""
    steps_over_min: float
    """Mean over the solved layouts of steps / the oracle's min_steps (NaN if none)."""
    successes: int
    """Layouts solved."""
    solvable_layouts: int
    """Layouts the oracle solves."""
    success_rate_physics: float = math.nan
    """Percentage of the layouts the physics planner solves that were solved (NaN if none
    is, or if the planner's verdicts were not given)."""
    steps_over_best: float = math.nan
    """Mean over the solved layouts the planner also solves of steps / the planner's
    steps (the best known; NaN if none)."""
    physics_solvable_layouts: int = -1
    """Layouts the physics planner solves (-1: its verdicts were not given)."""

    def to_dict(self) -> dict[str, float | int]:
        """The metrics by name (NaN stays NaN; the JSON writer makes it null)."""
        return asdict(self)


def eval_metrics(success: np.ndarray, steps: np.ndarray, solvable: np.ndarray,
                 min_steps: np.ndarray, physics_solved: np.ndarray | None = None,
                 best_steps: np.ndarray | None = None) -> EvalMetrics:
    """The metrics of an evaluation, per layout: solved?, steps taken, the hard-disk
    oracle's verdicts (`solvable`, `min_steps`) and, if given, the physics planner's
    (`physics_solved`, `best_steps`: its steps where solved)."""
    ok = np.asarray(success, bool)
    steps = np.asarray(steps)
    solvable = np.asarray(solvable, bool)
    min_steps = np.asarray(min_steps)
    ratio_ok = ok & (min_steps > 0)
    physics: dict[str, float | int] = {}
    if physics_solved is not None:
        phys = np.asarray(physics_solved, bool)
        best = np.asarray(best_steps)
        best_ok = ok & phys & (best > 0)
        physics = {
            "success_rate_physics": success_rate(ok[phys]),
            "steps_over_best": (float((steps[best_ok] / best[best_ok]).mean())
                                if best_ok.any() else math.nan),
            "physics_solvable_layouts": int(phys.sum()),
        }
    return EvalMetrics(
        success_rate=success_rate(ok),
        mean_steps=mean_steps(ok, steps),
        success_rate_solvable=success_rate(ok[solvable]),
        steps_over_min=(float((steps[ratio_ok] / min_steps[ratio_ok]).mean())
                        if ratio_ok.any() else math.nan),
        successes=int(ok.sum()),
        solvable_layouts=int(solvable.sum()),
        **physics,
    )
