"""The numbers the tables and claims rest on: per-seed summaries of a curve, intervals, tests.

Per seed: `_final` (mean of the last evaluations), `_auc` (the curve's mean height),
`_volatility` (mean |change| over the second half of training), episodes to a success
threshold. Over seeds: `bootstrap_ci` (95% percentile bootstrap, seeds as the resampled
unit), Welch's and one-sample t-tests; `summary_table` puts them together per p.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from mixreplay.study.report.loading import ALL_METRICS, FINAL_WINDOW

N_RESAMPLES = 2000
"""Bootstrap resamples per interval."""


def bootstrap_ci(x: np.ndarray, seed: int = 0) -> tuple[float, float, float]:
    """(mean, low, high): the mean of the finite values of x and its 95% bootstrap interval."""
    from scipy.stats import bootstrap

    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return (math.nan, math.nan, math.nan)
    m = float(x.mean())
    if x.size == 1 or np.ptp(x) == 0:
        return (m, m, m) if x.size > 1 else (m, math.nan, math.nan)
    res = bootstrap((x,), np.mean, confidence_level=0.95, n_resamples=N_RESAMPLES,
                    method="percentile", rng=np.random.default_rng(seed))
    return (m, float(res.confidence_interval.low), float(res.confidence_interval.high))


def _nanmean(x: np.ndarray) -> float:
    """Mean of the finite values (NaN, without a warning, if there are none)."""
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    return float(x.mean()) if x.size else math.nan


def _final(a: np.ndarray, window: int = FINAL_WINDOW) -> np.ndarray:
    """Per seed: the mean of the last `window` evaluations (NaNs ignored)."""
    tail = a[:, -window:]
    with np.errstate(all="ignore"):
        out = np.array([np.nanmean(r) if np.isfinite(r).any() else math.nan for r in tail])
    return out


def _auc(a: np.ndarray, episodes: np.ndarray) -> np.ndarray:
    """Per seed: the mean height of the curve (trapezoid / episode span), over the
    evaluations that have a value (NaN only if none has)."""
    out = []
    for row in np.atleast_2d(a):
        ok = np.isfinite(row)
        x, y = episodes[ok], row[ok]
        if y.size == 0:
            out.append(math.nan)
        elif y.size == 1 or x[-1] == x[0]:
            out.append(float(y.mean()))
        else:
            out.append(float(np.trapezoid(y, x) / (x[-1] - x[0])))
    return np.asarray(out, float)


def _final_of(data: dict[str, Any], a: np.ndarray) -> np.ndarray:
    """`_final` over the study's final window (the last FINAL_WINDOW checkpoint intervals)."""
    return _final(a, data.get("final_window", FINAL_WINDOW))


def _volatility(a: np.ndarray) -> np.ndarray:
    """Per seed: mean |change| between consecutive checkpoints of the second half of
    training (after the initial rise, which is learning, not volatility)."""
    tail = a[:, a.shape[1] // 2:]
    if tail.shape[1] < 2:
        return np.full(a.shape[0], math.nan)
    d = np.abs(np.diff(tail, axis=1))
    return np.array([_nanmean(r) for r in d])


def summary_table(data: dict[str, Any]) -> list[dict[str, Any]]:
    """One row per p: final and AUC values of every metric with 95% intervals."""
    rows = []
    for p, d in data["by_p"].items():
        row: dict[str, Any] = {"p": p, "seeds": len(d["seeds"])}
        # Older results lack the physics metrics; ObstacleNav's lack the task metrics.
        for m in (m for m in ALL_METRICS if m in d):
            final = _final(d[m], data.get("final_window", FINAL_WINDOW))
            for label, values in (("final", final), ("auc", _auc(d[m], data["episodes"]))):
                mean, lo, hi = bootstrap_ci(values)
                row[f"{m}_{label}"] = mean
                row[f"{m}_{label}_lo"] = lo
                row[f"{m}_{label}_hi"] = hi
        mean, lo, hi = bootstrap_ci(_volatility(d["success_rate"]))
        row.update(volatility=mean, volatility_lo=lo, volatility_hi=hi)
        rows.append(row)
    return rows


def _welch(a: np.ndarray, b: np.ndarray, alternative: str) -> float:
    from scipy.stats import ttest_ind

    a, b = a[np.isfinite(a)], b[np.isfinite(b)]
    if a.size < 2 or b.size < 2:
        return math.nan
    if np.ptp(np.concatenate([a, b])) == 0:
        return 1.0
    return float(ttest_ind(a, b, equal_var=False, alternative=alternative).pvalue)


def _one_sample(x: np.ndarray, alternative: str) -> float:
    """One-sample t-test of mean 0 (NaN with fewer than 2 finite values)."""
    from scipy.stats import ttest_1samp

    x = x[np.isfinite(x)]
    if x.size < 2:
        return math.nan
    if np.ptp(x) == 0:
        return 1.0 if not (x[0] > 0 if alternative == "greater" else x[0] < 0) else 0.0
    return float(ttest_1samp(x, 0.0, alternative=alternative).pvalue)


def _finite_mean(x: np.ndarray) -> float:
    return float(np.nanmean(x)) if np.isfinite(x).any() else math.nan


def _episodes_to_threshold(curves: np.ndarray, episodes: np.ndarray, threshold: float,
                           never: float) -> np.ndarray:
    """Per seed: the first checkpoint episode with success >= threshold (else `never`)."""
    out = []
    for row in curves:
        hit = np.flatnonzero(row >= threshold)
        out.append(float(episodes[hit[0]]) if hit.size else never)
    return np.asarray(out)


def interpolated_episodes_to_threshold(curves: np.ndarray, episodes: np.ndarray,
                                       threshold: float, never: float) -> np.ndarray:
    """Per seed: where the success curve first reaches `threshold` (> 0), the curve linear
    between evaluations and from (0, 0) before the first; `never` if it does not."""
    xs = np.r_[0.0, np.asarray(episodes, float)]
    out = []
    for row in curves:
        ys = np.r_[0.0, np.asarray(row, float)]
        hit = np.flatnonzero(ys[1:] >= threshold)
        if not hit.size:
            out.append(never)
            continue
        i = hit[0] + 1
        x0, x1, y0, y1 = xs[i - 1], xs[i], ys[i - 1], ys[i]
        out.append(float(x1 if y1 <= y0 else x0 + (threshold - y0) / (y1 - y0) * (x1 - x0)))
    return np.asarray(out)


def _first_half_auc(a: np.ndarray, episodes: np.ndarray) -> np.ndarray:
    """Per seed: the success AUC over the evaluations of the first half of training."""
    half = episodes <= episodes[-1] / 2
    if half.sum() < 1:
        half[0] = True
    return _auc(a[:, half], episodes[half])
