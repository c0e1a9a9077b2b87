"""`mixreplay report RUN_DIR`: figures, tables and the paper's claims, from saved results only.

`write_report(run_dir)` reads `study.json`, `stages/*.json` and every finished cell's
`result.json` (format: `study.run_folder`) and writes into `run_dir/report/`:

Every evaluation is made with two acting policies (`study.evaluate`): 'deterministic'
(softmax of the logits) and 'sampled' (the Gumbel-softmax sample, openai/maddpg's only
acting function, hence what the paper's figures show). Everything below is made for
each: unsuffixed files are the deterministic policy's, `_sampled` files the sampled
one's; the config's `eval_policy` names the headline one (first in report.md).

- `success.png`, `steps.png`, `success_solvable.png`, `steps_over_min.png`: the metric
  against training episodes, one line per p (mean over seeds), with a 95% bootstrap
  confidence band over seeds (scipy.stats.bootstrap, percentile method, seeds as the
  resampled unit; no band with one seed).
- `table.csv`, `table.md`: per p, the final value (mean over the last FINAL_WINDOW
  checkpoints of each seed, then over seeds) and the area under the curve (trapezoid
  over checkpoints divided by the episode span, i.e. the curve's mean height), each
  with its 95% bootstrap interval over seeds.
- `claims.json` (`claims_sampled.json`): the paper's four claims, each with its test,
  numbers and verdict.
- `report.md`: all of it, figures embedded.

The claims and their tests (ALPHA = 0.05; a claim "holds" only if the effect has the
claimed direction and the test is significant, except claim 1, a claim of similarity):

1. p=0 and p=1 reach similar success: final success of the two ratios, an equivalence
   test (TOST, two one-sided Welch t-tests) with margin SIMILAR_MARGIN percentage
   points. Holds if both one-sided tests reject at ALPHA (the difference is shown to
   lie within the margin; a mere failure to find a difference does not count).
2. p=1 converges faster: per seed, the episode at which the success curve first reaches
   `success_fraction` x the lower of the two ratios' mean final success, the curve
   taken linear between evaluations and from (episode 0, success 0) before the first
   one (so seeds do not tie on the evaluation grid); a seed that never reaches it
   counts as episodes + eval_every. One-sided Mann-Whitney U test (p=1 fewer
   episodes). Also shown: the success AUC over the first half of training.
3. p=1 takes fewer steps: final mean steps over successes, one-sided Welch t-test.
4. p=0.5 is the most volatile and the worst: volatility = mean absolute change of the
   success rate between consecutive checkpoints of the second half of training
   (percentage points; the first half is the learning rise), per seed. Holds
   if p=0.5 has the highest mean volatility, the lowest success AUC and the highest
   final mean steps of all swept ratios, and one-sided Welch t-tests against p=0 and
   p=1 are significant for volatility and success AUC.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mixreplay.agent.ddpg import LearnerConfig
from mixreplay.errors import MixreplayError
from mixreplay.fileio import atomic_target, atomic_write_bytes, read_json, write_csv, write_json
from mixreplay.study.run_folder import (
    STUDY_FILE,
    StudyError,
    load_results,
    read_stage,
    stage_path,
)

FINAL_WINDOW = 3
"""Checkpoints averaged for a seed's final value (the last 300 episodes by default)."""
ALPHA = 0.05
"""Significance level of the claim tests."""
SIMILAR_MARGIN = 10.0
"""Largest difference of final success (percentage points) still called similar."""
N_RESAMPLES = 2000
"""Bootstrap resamples per interval."""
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


POLICIES = {"deterministic": "", "sampled": "_sampled"}
"""Evaluation policy -> suffix of its metrics in result.json and of its report files."""
NO_SUCCESS_RULE = ("a checkpoint with no success counts as the episode limit "
                   "({max_steps} steps) in mean steps (each of its episodes ran that long); "
                   "steps / bound averages the checkpoints that have a value")
"""How checkpoints without any solved layout enter the steps figures (no n/a)."""


class ReportError(MixreplayError, RuntimeError):
    """The run folder cannot be reported; the message says why."""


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


def collect(run_dir: str | Path) -> dict[str, Any]:
    """Arrays of every metric: {p: {metric: (seeds, checkpoints)}}, plus config and episodes."""
    run_dir = Path(run_dir)
    try:
        results = load_results(run_dir)
    except StudyError as e:
        raise ReportError(str(e)) from None
    if not results:
        raise ReportError(f"{run_dir}: no finished cell yet (cells/*/result.json)")
    config = read_json(run_dir / STUDY_FILE, "study config", error=ReportError)["config"]
    episodes = [e["episode"] for e in results[0]["evaluation"]]
    by_p: dict[float, dict[str, Any]] = {}
    for r in results:
        if [e["episode"] for e in r["evaluation"]] != episodes:
            raise ReportError(f"{r['cell']}: checkpoints differ from the other cells'")
        keys = [m + suffix for m in METRICS for suffix in POLICIES.values()]
        d = by_p.setdefault(float(r["p"]), {"seeds": [], **{k: [] for k in keys}})
        d["seeds"].append(r["seed"])
        for k in keys:
            d[k].append([math.nan if e.get(k) is None else float(e[k])
                         for e in r["evaluation"]])
    max_steps = _max_steps()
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
            "eval_every": eval_every, "max_steps": max_steps, "policies": policies,
            "final_window": max(1, FINAL_WINDOW * config["checkpoint_every"] // eval_every)}


def _max_steps() -> int:
    from mixreplay.env.core import EnvParams

    return int(EnvParams().max_steps)


def policy_view(data: dict[str, Any], policy: str) -> dict[str, Any]:
    """`data` with the metrics of `policy` (one of POLICIES) under the plain names."""
    suffix = POLICIES[policy]
    by_p = {p: {"seeds": d["seeds"], **{m: d[m + suffix] for m in METRICS}}
            for p, d in data["by_p"].items()}
    return {**data, "by_p": by_p, "policy": policy}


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
        for m in (m for m in METRICS if m in d):  # older results lack the physics metrics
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


def _fmt(x: float, nd: int = 1) -> str:
    return "n/a" if x is None or not math.isfinite(x) else f"{x:.{nd}f}"


def _verdict(direction: bool | None, pvalue: float) -> tuple[bool, str]:
    if direction is None:
        return False, "not testable"
    if not direction:
        return False, "does not hold"
    if not math.isfinite(pvalue):
        return False, "direction agrees, not testable (too few seeds)"
    if pvalue < ALPHA:
        return True, "holds"
    return False, f"direction agrees, not significant (p = {pvalue:.3f} >= {ALPHA})"


@dataclass(frozen=True)
class ClaimRecord:
    """One of the paper's claims tested on the study's results (a row of claims.json)."""

    claim: str
    """The claim, as the paper makes it."""
    holds: bool
    """True only if the effect has the claimed direction and the test is significant."""
    verdict: str
    """holds / does not hold / why it cannot be decided."""
    test: str
    """The test used."""
    numbers: dict[str, Any]
    """The figures the verdict rests on."""
    detail: str
    """The figures in words."""

    def to_dict(self) -> dict[str, Any]:
        """The claims.json entry."""
        return asdict(self)


def _not_testable(title: str, need: list[float], have: set[float]) -> ClaimRecord:
    return ClaimRecord(title, False, "not testable", "", {},
                       f"needs ratios {need} in the sweep (have {sorted(have)})")


def _finite_mean(x: np.ndarray) -> float:
    return float(np.nanmean(x)) if np.isfinite(x).any() else math.nan


def claim_similar_success(data: dict[str, Any]) -> ClaimRecord:
    """Claim 1: p=0 and p=1 reach similar success (TOST within +-SIMILAR_MARGIN points)."""
    title = "p=0 and p=1 reach similar success"
    by_p = data["by_p"]
    if not {0.0, 1.0} <= set(by_p):
        return _not_testable(title, [0.0, 1.0], set(by_p))
    a, b = _final_of(data, by_p[0.0]["success_rate"]), _final_of(data, by_p[1.0]["success_rate"])
    diff = _nanmean(b) - _nanmean(a)
    p_low = _welch(b + SIMILAR_MARGIN, a, "greater")  # H0: diff <= -margin
    p_high = _welch(b - SIMILAR_MARGIN, a, "less")  # H0: diff >= +margin
    p_value = max(p_low, p_high)
    holds, verdict = _verdict(abs(diff) < SIMILAR_MARGIN, p_value)
    return ClaimRecord(
        title, holds, verdict,
        test=(f"equivalence test (TOST: two one-sided Welch t-tests) on final success "
              f"(mean of the last {FINAL_WINDOW} checkpoints per seed) with margin "
              f"+-{SIMILAR_MARGIN:g} points; similar = TOST p < {ALPHA}"),
        numbers={"final_success_p0": _nanmean(a), "final_success_p1": _nanmean(b),
                 "difference": diff, "p_value": p_value,
                 "welch_difference_p_value": _welch(a, b, "two-sided")},
        detail=(f"final success {_fmt(_nanmean(a))}% (p=0) vs {_fmt(_nanmean(b))}% "
                f"(p=1), difference {_fmt(diff)} points, TOST p = {_fmt(p_value, 3)} "
                f"(Welch test of a difference: p = "
                f"{_fmt(_welch(a, b, 'two-sided'), 3)})"),
    )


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


def claim_faster_convergence(data: dict[str, Any]) -> ClaimRecord:
    """Claim 2: p=1 reaches the success threshold in fewer episodes (Mann-Whitney U on the
    interpolated episodes to threshold)."""
    title = "p=1 converges faster"
    by_p, episodes, cfg = data["by_p"], data["episodes"], data["config"]
    if not {0.0, 1.0} <= set(by_p):
        return _not_testable(title, [0.0, 1.0], set(by_p))
    s0, s1 = by_p[0.0]["success_rate"], by_p[1.0]["success_rate"]
    level = min(_nanmean(_final_of(data, s0)), _nanmean(_final_of(data, s1)))
    threshold = cfg.get("success_fraction", 0.8) * level
    eval_every = data.get("eval_every", cfg["checkpoint_every"])
    never = float(episodes[-1] + eval_every)
    e0 = interpolated_episodes_to_threshold(s0, episodes, threshold, never)
    e1 = interpolated_episodes_to_threshold(s1, episodes, threshold, never)
    grid0 = _episodes_to_threshold(s0, episodes, threshold, never)
    grid1 = _episodes_to_threshold(s1, episodes, threshold, never)
    if not threshold > 0:
        p_value, direction = math.nan, None
    else:
        from scipy.stats import mannwhitneyu

        direction = bool(e1.mean() < e0.mean())
        enough = len(e0) >= 2 and len(e1) >= 2
        if enough and np.ptp(np.r_[e0, e1]) > 0:
            p_value = float(mannwhitneyu(e1, e0, alternative="less").pvalue)
        else:
            p_value = 1.0 if enough else math.nan
    holds, verdict = _verdict(direction, p_value)
    if direction is None:
        verdict = "not testable (no learning: final success is 0 for p=0 or p=1)"
    auc0 = float(_nanmean(_auc(s0, episodes)))
    auc1 = float(_nanmean(_auc(s1, episodes)))
    half0 = _first_half_auc(s0, episodes)
    half1 = _first_half_auc(s1, episodes)
    return ClaimRecord(
        title, holds, verdict,
        test=(f"episodes until success first reaches {cfg.get('success_fraction', 0.8)}"
              f" x the lower final success of p=0 and p=1 ({_fmt(threshold)}%), per "
              f"seed, interpolated linearly between evaluations (from 0% at episode 0; "
              f"never = {int(never)}); one-sided Mann-Whitney U"),
        numbers={"threshold": threshold, "episodes_p0": e0.tolist(),
                 "episodes_p1": e1.tolist(), "p_value": p_value,
                 "grid_episodes_p0": grid0.tolist(), "grid_episodes_p1": grid1.tolist(),
                 "success_auc_p0": auc0, "success_auc_p1": auc1,
                 "first_half_auc_p0": _nanmean(half0), "first_half_auc_p1": _nanmean(half1),
                 "first_half_auc_p_value": _welch(half1, half0, "greater")},
        detail=(f"mean episodes to {_fmt(threshold)}%: {_fmt(e0.mean(), 0)} (p=0) vs "
                f"{_fmt(e1.mean(), 0)} (p=1), U-test p = {_fmt(p_value, 3)}; first-half "
                f"success AUC {_fmt(_nanmean(half0))} vs {_fmt(_nanmean(half1))} (Welch p = "
                f"{_fmt(_welch(half1, half0, 'greater'), 3)}); success AUC {_fmt(auc0)} vs "
                f"{_fmt(auc1)}"),
    )


def claim_fewer_steps(data: dict[str, Any]) -> ClaimRecord:
    """Claim 3: p=1 takes fewer steps to the goal (one-sided Welch t-test)."""
    title = "p=1 takes fewer steps"
    by_p = data["by_p"]
    if not {0.0, 1.0} <= set(by_p):
        return _not_testable(title, [0.0, 1.0], set(by_p))
    a, b = _final_of(data, by_p[0.0]["mean_steps"]), _final_of(data, by_p[1.0]["mean_steps"])
    steps_p0, steps_p1 = _finite_mean(a), _finite_mean(b)
    if np.isfinite(a).any() and np.isfinite(b).any():
        direction = bool(np.nanmean(b) < np.nanmean(a))
    else:
        direction = None
    p_value = _welch(b, a, "less")
    holds, verdict = _verdict(direction, p_value)
    ratio_p0 = _nanmean(_final_of(data, by_p[0.0]["steps_over_min"]))
    ratio_p1 = _nanmean(_final_of(data, by_p[1.0]["steps_over_min"]))
    return ClaimRecord(
        title, holds, verdict,
        test=(f"one-sided Welch t-test on final mean steps over successes (last "
              f"{FINAL_WINDOW} checkpoints per seed)"),
        numbers={"final_steps_p0": steps_p0, "final_steps_p1": steps_p1,
                 "p_value": p_value, "steps_over_min_p0": ratio_p0,
                 "steps_over_min_p1": ratio_p1},
        detail=(f"final mean steps {_fmt(steps_p0)} (p=0) vs {_fmt(steps_p1)} (p=1), Welch p = "
                f"{_fmt(p_value, 3)}; steps / oracle bound {_fmt(ratio_p0, 2)} vs "
                f"{_fmt(ratio_p1, 2)}"),
    )


def claim_half_most_volatile(data: dict[str, Any]) -> ClaimRecord:
    """Claim 4: p=0.5 is the most volatile and the worst of the swept ratios."""
    title = "p=0.5 is the most volatile and the worst"
    by_p, episodes = data["by_p"], data["episodes"]
    if not {0.0, 0.5, 1.0} <= set(by_p):
        return _not_testable(title, [0.0, 0.5, 1.0], set(by_p))
    vol = {p: _volatility(d["success_rate"]) for p, d in by_p.items()}
    auc = {p: _auc(d["success_rate"], episodes) for p, d in by_p.items()}
    steps = {p: _final_of(data, d["mean_steps"]) for p, d in by_p.items()}
    mean = _finite_mean
    most_volatile = max(vol, key=lambda p: mean(vol[p]))
    worst_auc = min(auc, key=lambda p: mean(auc[p]))
    finite_steps = {p: mean(v) for p, v in steps.items() if math.isfinite(mean(v))}
    worst_steps = max(finite_steps, key=finite_steps.get) if finite_steps else None
    direction = most_volatile == 0.5 and worst_auc == 0.5 and worst_steps == 0.5
    p_values = {
        "volatility_vs_p0": _welch(vol[0.0], vol[0.5], "less"),
        "volatility_vs_p1": _welch(vol[1.0], vol[0.5], "less"),
        "success_auc_vs_p0": _welch(auc[0.5], auc[0.0], "less"),
        "success_auc_vs_p1": _welch(auc[0.5], auc[1.0], "less"),
    }
    largest_p = (max(p_values.values()) if all(math.isfinite(v) for v in p_values.values())
                 else math.nan)
    holds, verdict = _verdict(direction, largest_p)
    return ClaimRecord(
        title, holds, verdict,
        test=("volatility = mean |change| of success between consecutive checkpoints "
              "(second half of training); "
              "p=0.5 must rank most volatile, lowest success AUC and highest final "
              "steps of all ratios, and one-sided Welch t-tests vs p=0 and p=1 on "
              "volatility and success AUC must all be significant"),
        numbers={"volatility": {str(p): mean(v) for p, v in vol.items()},
                 "success_auc": {str(p): mean(v) for p, v in auc.items()},
                 "final_steps": {str(p): mean(v) for p, v in steps.items()},
                 "p_values": p_values},
        detail=(f"most volatile p={most_volatile}, lowest success AUC p={worst_auc}, "
                f"most steps p={worst_steps}; volatility "
                + ", ".join(f"p={p}: {_fmt(mean(v))}" for p, v in vol.items())
                + "; largest test p-value " + _fmt(largest_p, 3)),
    )


CLAIMS = (claim_similar_success, claim_faster_convergence, claim_fewer_steps,
          claim_half_most_volatile)
"""The paper's four claims, in the order of the module docstring."""


def check_claims(data: dict[str, Any]) -> list[ClaimRecord]:
    """The paper's four claims, each with test, numbers, verdict (see the module docstring)."""
    return [claim(data) for claim in CLAIMS]


def _cross_variant_claims_here(run_dir: Path | None) -> list[ClaimRecord]:
    """The two cross-variant claims in a one-grid report: not testable here (they need
    variants), or where a study with variants tests them."""
    study = read_json(run_dir / STUDY_FILE, "study config", error=ReportError) if run_dir else {}
    if isinstance(study, dict) and study.get("variant"):
        why = ("tested across the study's variants, in the report of the run folder two "
               "levels up (../../report/report.md)")
        verdict = "tested across variants"
    else:
        why = None
        verdict = "not testable"
    out = []
    for title, axis in ((QUALITY_CLAIM, "quality"), (ALIGNMENT_CLAIM, "alignment")):
        detail = why or (f"needs variants along the {axis} axis (e.g. `mixreplay study "
                         f"--variants {axis}`); this run has one grid")
        out.append(ClaimRecord(title, False, verdict, "", {}, detail))
    return out


def plot_metric(data: dict[str, Any], metric: str, path: Path) -> Path:
    """One PNG: the metric against episodes, a line per p and its 95% band over seeds."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    label, _ = METRICS[metric]
    episodes = data["episodes"]
    fig, ax = plt.subplots(figsize=(7, 4.2), dpi=120)
    cmap = plt.get_cmap("viridis")
    ps = list(data["by_p"])
    for i, p in enumerate(ps):
        a = data["by_p"][p][metric]
        stats = np.array([bootstrap_ci(a[:, j], seed=j) for j in range(a.shape[1])])
        color = cmap(0.9 * i / max(len(ps) - 1, 1))
        ax.plot(episodes, stats[:, 0], marker="o", ms=3, color=color,
                label=f"p = {p:g} ({a.shape[0]} seeds)")
        if np.isfinite(stats[:, 1]).any():
            ax.fill_between(episodes, stats[:, 1], stats[:, 2], color=color, alpha=0.2, lw=0)
    ax.set_xlabel("training episodes")
    ax.set_ylabel(label)
    if metric.startswith("success"):
        ax.set_ylim(-2, 102)
    ax.grid(alpha=0.3)
    ax.legend(title="demonstration ratio", fontsize=8)
    policy = f" ({data['policy']} policy)" if "policy" in data else ""
    ax.set_title(f"{label}{policy}: mean over seeds, 95% bootstrap band", fontsize=9)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        with atomic_target(path) as tmp:  # a unique temporary name: concurrent reports are safe
            fig.savefig(tmp, format=path.suffix.lstrip(".") or "png")
    finally:
        plt.close(fig)
    return path


def _ci(row: dict[str, Any], key: str, nd: int = 1) -> str:
    m, lo, hi = row[key], row[f"{key}_lo"], row[f"{key}_hi"]
    if m is None or not math.isfinite(m):
        return "n/a"
    if lo is None or not math.isfinite(lo):
        return _fmt(m, nd)
    return f"{_fmt(m, nd)} [{_fmt(lo, nd)}, {_fmt(hi, nd)}]"


def markdown_table(rows: list[dict[str, Any]]) -> str:
    """The summary table as Markdown (means with 95% intervals)."""
    # The physics columns only where the run has the planner's verdicts (older runs do not).
    physics = any(math.isfinite(r.get("success_rate_physics_final", math.nan)) for r in rows)
    cols = [("final success %", "success_rate_final", 1)]
    if physics:
        cols.append(("final success % (physics-solvable)", "success_rate_physics_final", 1))
    cols += [("final success % (hard-disk solvable)", "success_rate_solvable_final", 1),
             ("final mean steps", "mean_steps_final", 1)]
    if physics:
        cols.append(("final steps / best known", "steps_over_best_final", 2))
    cols += [("final steps / hard-disk bound", "steps_over_min_final", 2),
             ("success AUC %", "success_rate_auc", 1), ("steps AUC", "mean_steps_auc", 1),
             ("volatility (pp)", "volatility", 1)]
    lines = ["| p | seeds | " + " | ".join(c[0] for c in cols) + " |",
             "|" + "---|" * (len(cols) + 2)]
    for r in rows:
        lines.append(f"| {r['p']:g} | {r['seeds']} | "
                     + " | ".join(_ci(r, key, nd) for _, key, nd in cols) + " |")
    return "\n".join(lines) + "\n"



def _claim_rows(claims: list[ClaimRecord]) -> list[str]:
    """The Markdown table of claims: header, then one row per claim."""
    rows = ["| claim | verdict | numbers | test |", "|---|---|---|---|"]
    for c in claims:
        note = "" if c.verdict in ("holds", "does not hold") else f" ({c.verdict})"
        rows.append(f"| {c.claim} | **{'HOLDS' if c.holds else 'does not hold'}**"
                    f"{note} | {c.detail} | {c.test} |")
    return rows

def _policy_section(data: dict[str, Any], policy: str, out: Path, headline: bool
                    ) -> tuple[list[str], list[ClaimRecord]]:
    """Figures, table and claims of one evaluation policy; its report.md lines."""
    view = policy_view(data, policy)
    suffix = POLICIES[policy]
    figures = {m: plot_metric(view, m, out / fname.replace(".png", f"{suffix}.png"))
               for m, (_, fname) in METRICS.items()
               if m in view["by_p"][next(iter(view["by_p"]))]
               and any(np.isfinite(d[m]).any() for d in view["by_p"].values())}
    rows = summary_table(view)
    write_csv(out / f"table{suffix}.csv", rows)
    table_md = markdown_table(rows)
    atomic_write_bytes(out / f"table{suffix}.md", table_md.encode())
    claims = check_claims(view) + _cross_variant_claims_here(out.parent)
    what = ("softmax(logits), no noise" if policy == "deterministic" else
            "the Gumbel-softmax sample, seeded per layout: openai/maddpg's acting function, "
            "so the policy the paper's figures show")
    lines = [f"## {'Headline: ' if headline else ''}{policy} policy ({what})", "",
             "### Learning curves", ""]
    for m, path in figures.items():
        lines += [f"![{METRICS[m][0]}]({path.name})", ""]
    lines += ["### Final values and area under the curve", "", table_md,
              "### The paper's claims", "", *_claim_rows(claims), ""]
    write_json(out / f"claims{suffix}.json", [c.to_dict() for c in claims])
    return lines, claims


def _layout_lines(layouts: dict[str, Any], headline: str) -> list[str]:
    """What the evaluation layouts allow: solvable under the physics (the planner's
    certificates) and by the hard-disk oracle, i.e. a trained agent's ceiling."""
    sol = layouts["solvable"]
    n = len(sol)
    line = (f"- evaluation: {n} fixed layouts, both policies (headline: {headline}); "
            f"{sum(sol)} ({100 * sum(sol) / n:.0f}%) solvable by the hard-disk oracle")
    phys = layouts.get("physics_solved")
    if phys is None:
        return [line + " (no physics planner verdicts in this run folder)"]
    return [line + f", {sum(phys)} ({100 * sum(phys) / n:.0f}%) solvable under the env's "
            "own physics (the planner's key sequences replay to success in `core.step`): "
            f"a trained agent's success ceiling is therefore {100 * sum(phys) / n:.0f}%, "
            "against the paper's ~60% and its 'sometimes there was no path to the goal'"]


def _provenance_lines(run_dir: Path) -> list[str]:
    study = read_json(run_dir / STUDY_FILE, "study config", error=ReportError)
    prov = study.get("provenance")
    if not prov:
        return []
    versions = ", ".join(f"{k} {v}" for k, v in prov.get("versions", {}).items())
    machine = prov.get("machine", {})
    return [f"- made by mixreplay {prov.get('package_version')} (source digest "
            f"{str(prov.get('source_digest'))[:12]}), {versions}; machine: "
            f"{machine.get('cpu_model')}, {machine.get('cpu_count')} cores"]


def axis_lines(cfg: dict[str, Any], run_dir: Path | None = None) -> list[str]:
    """What the study's axes besides p are set to, where not at today's defaults (and
    the variant's name, in a variant's folder)."""
    lines = []
    study = read_json(run_dir / STUDY_FILE, "study config", error=ReportError) if run_dir else {}
    variant = study.get("variant") if isinstance(study, dict) else None
    if variant:
        over = ", ".join(f"{k} = {v!r}" for k, v in variant.get("overrides", {}).items())
        lines.append(f"- variant **{variant['name']}** of the study in `{run_dir.parent.parent}`"
                     f" ({over}); the cross-variant report and claims are in its report/")
    if cfg.get("demos") is None and cfg.get("demonstrator", "path") != "path":
        lines.append(f"- demonstrations recorded by the **{cfg['demonstrator']}** "
                     "demonstrator")
    budget = cfg.get("demo_budget")
    if budget is not None:
        lines.append(f"- demonstration budget: the mixture draws from the first **{budget}** "
                     "demonstration transitions only, reused after a full pass (a buffer of "
                     f"{cfg['buffer_size']} slots at p=1 uses each about "
                     f"{cfg['buffer_size'] / budget:.3g} times)")
    if cfg.get("alignment", "as-recorded") != "as-recorded":
        what = {"nearest-key": "the self-exploration actions replaced by the nearest keyboard "
                               "action before training",
                "canonical": "every action, from both sources, replaced by its force's "
                             "canonical 5-vector"}[cfg["alignment"]]
        lines.append(f"- action alignment **{cfg['alignment']}**: {what} (data.alignment)")
    return lines


def write_report(run_dir: str | Path) -> Path:
    """Write run_dir/report/ (figures, tables, claims per policy, report.md); returns
    report.md. A study with variants gets the cross-variant report
    (`write_variants_report`)."""
    run_dir = Path(run_dir)
    if _study_variants(run_dir):
        return write_variants_report(run_dir)
    data = collect(run_dir)
    out = run_dir / "report"
    out.mkdir(parents=True, exist_ok=True)
    cfg = data["config"]
    headline = cfg.get("eval_policy", "deterministic")
    policies = sorted(data["policies"], key=lambda pol: pol != headline)
    if not policies:
        raise ReportError(f"{run_dir}: the results hold no evaluation metrics")

    expected = len(cfg["ratios"]) * cfg["seeds"]
    stages = {n: read_stage(run_dir, n) for n in ("demos", "exploration", "eval_layouts")
              if stage_path(run_dir, n).exists()}
    lines = ["# Demonstration-ratio study", ""]
    lines.append(f"Run folder `{run_dir}`; {len(data['results'])} of {expected} cells finished.")
    lines.append("")
    lines.append(f"- ratios p: {', '.join(f'{p:g}' for p in cfg['ratios'])}; seeds: "
                 f"{cfg['seeds']} (from {cfg['first_seed']}); {cfg['episodes']} episodes per "
                 f"cell, a checkpoint every {cfg['checkpoint_every']}, an evaluation every "
                 f"{data['eval_every']}")
    if cfg.get("update_schedule", "per_episode") == "every_steps":
        schedule = f"one update per {cfg['update_every_steps']} environment steps"
    else:
        schedule = f"{cfg['updates_per_episode']} updates per episode"
    # A saved config without (some of) the learner's fields ran with their defaults
    # (StudyConfig.from_dict fills them in the same way).
    learner = {**LearnerConfig().to_dict(), **cfg.get("learner", {})}
    lines.append(f"- mixed buffer: {cfg['buffer_size']} slots; mode {cfg['mode']}; batch "
                 f"mixing {cfg['batch_mixing']}; batch {cfg['batch_size']}, {schedule}; "
                 f"gradient clip {learner['grad_clip']} "
                 f"({learner['grad_clip_mode']}); self-exploration learns from "
                 f"{cfg.get('learning_starts', 1024)} transitions")
    data_seeds = cfg.get("data_seeds", "shared")
    if data_seeds == "shared":
        lines.append(f"- data: **shared**, one self-exploration run and one demonstration set "
                     f"(data seed {cfg['data_seed']}) for every seed, so the intervals and "
                     "tests cover learner seeds only, not data variance")
    else:
        lines.append(f"- data: **per-seed**, seed s has its own self-exploration run and "
                     f"demonstrations (data seed {cfg['data_seed']} + s), so the intervals and "
                     "tests cover data variance too")
    mismatch = _source_mismatch(run_dir)
    for name in ("demos", "exploration"):
        if name in stages:
            s = stages[name]
            lines.append(f"- {name}: `{s['dataset_id']}` (digest {s['digest'][:12]}, "
                         f"{'made by the study' if s.get('made_by_study') else 'given'})")
        if name in mismatch:
            lines.append(f"  - **warning**: this dataset's source is {mismatch[name]!r}, not "
                         f"what --{name} should hold; used because of --allow-source-mismatch")
    if "eval_layouts" in stages:
        lines += _layout_lines(stages["eval_layouts"], headline)
    lines += axis_lines(cfg, run_dir)
    lines += _provenance_lines(run_dir)
    lines += ["", "How to read the tables: mean over seeds with 95% bootstrap intervals. "
              f"*Final*: mean of each seed's last {data['final_window']} evaluations (the "
              f"last {FINAL_WINDOW} checkpoint intervals). *AUC*: the curve's mean height over "
              "training (trapezoid over evaluations / episode span). *Volatility*: mean "
              "absolute change of success between consecutive evaluations of the second half "
              f"of training. No value is left out: {NO_SUCCESS_RULE.format(**data)}. "
              "*Convergence* (claim 2): episodes until the success curve, linear between "
              "evaluations, first reaches the threshold, so seeds do not tie on the "
              f"{data['eval_every']}-episode grid.", ""]
    for policy in policies:
        section, _ = _policy_section(data, policy, out, policy == headline)
        lines += section
    atomic_write_bytes(out / "report.md", "\n".join(lines).encode())
    return out / "report.md"


def _source_mismatch(run_dir: Path) -> dict[str, str]:
    """{role: source} of the datasets --allow-source-mismatch let through (study.json)."""
    study = read_json(Path(run_dir) / STUDY_FILE, "study config", error=ReportError)
    found = study.get("source_mismatch") if isinstance(study, dict) else None
    return found if isinstance(found, dict) else {}


def add_arguments(parser: Any) -> None:
    """Options of `mixreplay report`."""
    parser.add_argument("run_dir", metavar="RUN_DIR", help="A study's run folder")


def run(args: Any) -> int:
    """Write RUN_DIR/report from the saved results."""
    import sys

    try:
        path = write_report(args.run_dir)
    except ReportError as e:
        print(f"mixreplay report: error: {e}", file=sys.stderr)
        return 1
    print(f"report: {path}")
    return 0


# ----------------------------------------------------------------------------- variants
#
# A study with variants (study.variants) runs the (p, seed) grid once per variant. Two
# more claims are tested across them, with the same statistics as the four above:
#
# 5. "demonstration quality drives the speed-up of p=1": among variants that differ only
#    in their demonstrations (demonstrator, or --demos dataset, or demo_transitions), the
#    speed-up of p=1 per seed is the success AUC over the first half of training at p=1
#    minus that at p=0 (same seed: the same initial networks). A demonstration set's
#    quality is its own episodes' success rate (ties: fewer mean steps is better). Holds
#    if the best demonstrations give a larger speed-up than the worst (one-sided Welch
#    t-test, p < ALPHA) and, with 3 or more quality levels, the mean speed-ups rise with
#    quality (Spearman rank correlation > 0; its one-sided p is shown).
# 6. "action mismatch explains the mixed-ratio dip": among variants that differ only in
#    `alignment`, the dip of p=0.5 per seed is the mean success AUC of p=0 and p=1 minus
#    that of p=0.5 (> 0: p=0.5 below the pure ratios). Holds if the dip is present as
#    recorded (one-sided one-sample t-test, dip > 0) and smaller under every other
#    alignment mode in the run (one-sided Welch t-tests), all at p < ALPHA. The same is
#    shown for the volatility excess of p=0.5 (its volatility minus the mean of p=0's and
#    p=1's), which does not decide the verdict.

QUALITY_CLAIM = "demonstration quality drives the speed-up of p=1"
ALIGNMENT_CLAIM = "action mismatch explains the mixed-ratio dip"
_DEMO_FIELDS = ("demonstrator", "demos", "demo_transitions")
"""The fields in which quality variants differ (their demonstration sets)."""


def _study_variants(run_dir: Path) -> list[dict[str, Any]]:
    """The variants a run folder's study.json lists ([] for a one-grid study)."""
    path = Path(run_dir) / STUDY_FILE
    if not path.exists():
        return []
    study = read_json(path, "study config", error=ReportError)
    found = study.get("variants") if isinstance(study, dict) else None
    return [v for v in found if isinstance(v, dict) and "name" in v] if found else []


def _seed_values(d: dict[str, Any], values: np.ndarray) -> dict[int, float]:
    return {int(s): float(v) for s, v in zip(d["seeds"], values, strict=True)}


def _paired(a: dict[int, float], b: dict[int, float]) -> tuple[np.ndarray, np.ndarray]:
    seeds = sorted(set(a) & set(b))
    return np.asarray([a[s] for s in seeds]), np.asarray([b[s] for s in seeds])


def _one_sample(x: np.ndarray, alternative: str) -> float:
    """One-sample t-test of mean 0 (NaN with fewer than 2 finite values)."""
    from scipy.stats import ttest_1samp

    x = x[np.isfinite(x)]
    if x.size < 2:
        return math.nan
    if np.ptp(x) == 0:
        return 1.0 if not (x[0] > 0 if alternative == "greater" else x[0] < 0) else 0.0
    return float(ttest_1samp(x, 0.0, alternative=alternative).pvalue)


def _groups(variants: list[dict[str, Any]], axis_fields: tuple[str, ...]
            ) -> list[list[dict[str, Any]]]:
    """Variants grouped by their settings outside `axis_fields` (and outside what never
    changes a result), groups of 2+ members differing in them, largest first."""
    from mixreplay.study.config import StudyConfig

    groups: dict[str, list[dict[str, Any]]] = {}
    for v in variants:
        fp = StudyConfig.from_dict(v["config"]).fingerprint(exclude=axis_fields)
        groups.setdefault(repr(sorted(fp.items())), []).append(v)
    out = []
    for members in groups.values():
        values = {repr([m["config"].get(f) for f in axis_fields]) for m in members}
        if len(values) >= 2:
            out.append(members)
    return sorted(out, key=len, reverse=True)


def _quality_key(v: dict[str, Any]) -> tuple[float, float]:
    q = v.get("quality") or {}
    steps = q.get("mean_steps")
    return (float(q.get("success_rate", math.nan)),
            -float(steps) if steps is not None else -math.inf)


def claim_quality_speedup(variants: list[dict[str, Any]]) -> ClaimRecord:
    """Claim 5 (see above): the p=1 speed-up is larger with better demonstrations.

    `variants`: one dict per variant with name, config (StudyConfig.to_dict()), quality
    (`setup_stages.demo_quality` of its demonstrations) and data (a `policy_view`)."""
    title = QUALITY_CLAIM
    usable = [v for v in variants if {0.0, 1.0} <= set(v["data"]["by_p"])
              and math.isfinite(_quality_key(v)[0])]
    groups = _groups(usable, _DEMO_FIELDS)
    if not groups:
        return ClaimRecord(title, False, "not testable", "", {},
                           "needs 2 or more variants that differ only in their "
                           "demonstrations (e.g. --variants quality), each with p=0 and p=1 "
                           f"(this run: {', '.join(v['name'] for v in variants) or 'none'})")
    group = sorted(groups[0], key=_quality_key, reverse=True)
    speedup = {}
    for v in group:
        data = v["data"]
        by_p, episodes = data["by_p"], data["episodes"]
        a1 = _seed_values(by_p[1.0], _first_half_auc(by_p[1.0]["success_rate"], episodes))
        a0 = _seed_values(by_p[0.0], _first_half_auc(by_p[0.0]["success_rate"], episodes))
        x1, x0 = _paired(a1, a0)
        speedup[v["name"]] = x1 - x0
    best, worst = group[0]["name"], group[-1]["name"]
    means = {n: _nanmean(x) for n, x in speedup.items()}
    p_value = _welch(speedup[best], speedup[worst], "greater")
    rho = rho_p = math.nan
    if len(group) >= 3:
        from scipy.stats import spearmanr

        # quality as the rank of the full key (success, then fewer mean steps) that
        # picked best and worst; spearmanr ranks it again, equal keys sharing their mean rank
        keys = sorted({_quality_key(v) for v in group})
        q = [keys.index(_quality_key(v)) for v in group]
        m = [means[v["name"]] for v in group]
        if np.ptp(q) > 0 and np.ptp(m) > 0:
            res = spearmanr(q, m, alternative="greater")
            rho, rho_p = float(res.statistic), float(res.pvalue)
    direction = bool(means[best] > means[worst]) and (len(group) < 3 or rho > 0)
    holds, verdict = _verdict(direction, p_value)
    quality = {v["name"]: (v.get("quality") or {}).get("success_rate") for v in group}
    order = ", ".join(f"{v['name']} ({_fmt(quality[v['name']])}% success, speed-up "
                      f"{_fmt(means[v['name']])} pp)" for v in group)
    return ClaimRecord(
        title, holds, verdict,
        test=("speed-up per seed = first-half success AUC at p=1 minus at p=0 (same seed); "
              "demonstration quality = success rate of the demonstrations' own episodes, "
              "ties broken by fewer mean steps; one-sided Welch t-test best vs worst "
              f"demonstrations (p < {ALPHA}), and with 3+ levels the mean speed-ups must "
              "rise with quality (Spearman rho > 0, quality as that rank)"),
        numbers={"variants": [v["name"] for v in group], "demo_success_rate": quality,
                 "speedup": {n: x.tolist() for n, x in speedup.items()},
                 "mean_speedup": means, "best": best, "worst": worst, "p_value": p_value,
                 "spearman_rho": rho, "spearman_p_value": rho_p},
        detail=(f"best to worst: {order}; Welch p = {_fmt(p_value, 3)} ({best} vs {worst}); "
                f"Spearman rho = {_fmt(rho, 2)} (p = {_fmt(rho_p, 3)})"),
    )


def _dip(data: dict[str, Any], metric: str) -> np.ndarray:
    """Per seed: the mean of p=0's and p=1's value minus p=0.5's (success AUC) or, for
    'volatility', p=0.5's volatility minus the mean of p=0's and p=1's."""
    by_p, episodes = data["by_p"], data["episodes"]

    def per_seed(p: float) -> dict[int, float]:
        a = by_p[p]["success_rate"]
        values = _auc(a, episodes) if metric == "auc" else _volatility(a)
        return _seed_values(by_p[p], values)

    v0, vh, v1 = per_seed(0.0), per_seed(0.5), per_seed(1.0)
    seeds = sorted(set(v0) & set(vh) & set(v1))
    pure = np.asarray([(v0[s] + v1[s]) / 2 for s in seeds])
    half = np.asarray([vh[s] for s in seeds])
    return pure - half if metric == "auc" else half - pure


def claim_alignment_dip(variants: list[dict[str, Any]]) -> ClaimRecord:
    """Claim 6 (see above): the p=0.5 dip appears as recorded and shrinks when the
    actions are aligned. `variants` as in `claim_quality_speedup`."""
    title = ALIGNMENT_CLAIM
    usable = [v for v in variants if {0.0, 0.5, 1.0} <= set(v["data"]["by_p"])]
    groups = [g for g in _groups(usable, ("alignment",))
              if any(v["config"].get("alignment", "as-recorded") == "as-recorded" for v in g)]
    if not groups:
        return ClaimRecord(title, False, "not testable", "", {},
                           "needs variants that differ only in their action alignment, one of "
                           "them as-recorded (e.g. --variants alignment), each with p=0, 0.5 "
                           f"and 1 (this run: {', '.join(v['name'] for v in variants) or 'none'})")
    group = groups[0]
    mode = {v["name"]: v["config"].get("alignment", "as-recorded") for v in group}
    recorded = next(v["name"] for v in group if mode[v["name"]] == "as-recorded")
    aligned = [v["name"] for v in group if mode[v["name"]] != "as-recorded"]
    data = {v["name"]: v["data"] for v in group}
    out: dict[str, Any] = {}
    for metric in ("auc", "volatility"):
        dips = {n: _dip(data[n], metric) for n in data}
        p_values = {f"{recorded} > 0": _one_sample(dips[recorded], "greater")}
        for n in aligned:
            p_values[f"{recorded} > {n}"] = _welch(dips[recorded], dips[n], "greater")
        direction = _nanmean(dips[recorded]) > 0 and all(
            _nanmean(dips[n]) < _nanmean(dips[recorded]) for n in aligned)
        largest = (max(p_values.values()) if all(math.isfinite(x) for x in p_values.values())
                   else math.nan)
        out[metric] = {"dips": {n: x.tolist() for n, x in dips.items()},
                       "mean_dip": {n: _nanmean(x) for n, x in dips.items()},
                       "aligned_dip_p_values": {n: _one_sample(dips[n], "greater")
                                                for n in aligned},
                       "p_values": p_values, "p_value": largest,
                       "direction": bool(direction), "verdict": _verdict(direction, largest)[1]}
    holds, verdict = _verdict(out["auc"]["direction"], out["auc"]["p_value"])

    def words(metric: str, unit: str) -> str:
        m = out[metric]["mean_dip"]
        return ", ".join(f"{n} ({mode[n]}) {_fmt(m[n])}{unit}" for n in data)

    return ClaimRecord(
        title, holds, verdict,
        test=("dip of p=0.5 per seed = mean success AUC of p=0 and p=1 minus that of p=0.5; "
              "holds if the as-recorded dip is > 0 (one-sided one-sample t-test) and larger "
              "than under every other alignment mode (one-sided Welch t-tests), all at p < "
              f"{ALPHA}; the volatility excess of p=0.5 is tested the same way and shown"),
        numbers={"variants": list(data), "alignment": mode, "as_recorded": recorded,
                 "p_value": out["auc"]["p_value"], "auc_dip": out["auc"],
                 "volatility_excess": out["volatility"]},
        detail=(f"mean dip of p=0.5 in success AUC: {words('auc', ' pp')}; largest p = "
                f"{_fmt(out['auc']['p_value'], 3)}. Volatility excess of p=0.5: "
                f"{words('volatility', ' pp')}; {out['volatility']['verdict']} (largest p = "
                f"{_fmt(out['volatility']['p_value'], 3)})"),
    )


VARIANT_CLAIMS = (claim_quality_speedup, claim_alignment_dip)
"""The two claims tested across a study's variants."""
CROSS_COLUMNS = (("final success %", "success_rate_final", 1),
                 ("success AUC %", "success_rate_auc", 1),
                 ("final mean steps", "mean_steps_final", 1),
                 ("volatility (pp)", "volatility", 1))
"""The cross-variant table's columns (means with 95% bootstrap intervals)."""


def variants_table(tables: dict[str, list[dict[str, Any]]]) -> str:
    """Markdown: one row per variant x p (tables: variant -> summary_table rows)."""
    lines = ["| variant | p | seeds | " + " | ".join(c[0] for c in CROSS_COLUMNS) + " |",
             "|" + "---|" * (len(CROSS_COLUMNS) + 3)]
    for name, rows in tables.items():
        for r in rows:
            lines.append(f"| {name} | {r['p']:g} | {r['seeds']} | "
                         + " | ".join(_ci(r, key, nd) for _, key, nd in CROSS_COLUMNS) + " |")
    return "\n".join(lines) + "\n"


def plot_variants(views: list[dict[str, Any]], path: Path) -> Path:
    """One PNG: a panel of success curves per variant (a line per p, 95% bands over
    seeds), on shared axes."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = len(views)
    cols = min(n, 4)
    rows = -(-n // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 2.6 * rows), dpi=110,
                             sharex=True, sharey=True, squeeze=False)
    cmap = plt.get_cmap("viridis")
    for ax, v in zip(axes.flat, views, strict=False):
        data = v["data"]
        ps = list(data["by_p"])
        for i, p in enumerate(ps):
            a = data["by_p"][p]["success_rate"]
            stats = np.array([bootstrap_ci(a[:, j], seed=j) for j in range(a.shape[1])])
            color = cmap(0.9 * i / max(len(ps) - 1, 1))
            ax.plot(data["episodes"], stats[:, 0], color=color, lw=1.2, label=f"p = {p:g}")
            if np.isfinite(stats[:, 1]).any():
                ax.fill_between(data["episodes"], stats[:, 1], stats[:, 2], color=color,
                                alpha=0.2, lw=0)
        ax.set_title(v["name"], fontsize=9)
        ax.set_ylim(-2, 102)
        ax.grid(alpha=0.3)
    for ax in axes.flat[n:]:
        ax.axis("off")
    axes.flat[0].legend(fontsize=7)
    fig.supxlabel("training episodes", fontsize=9)
    fig.supylabel("success rate (%)", fontsize=9)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        with atomic_target(path) as tmp:
            fig.savefig(tmp, format="png")
    finally:
        plt.close(fig)
    return path


def _variant_entries(run_dir: Path) -> tuple[list[dict[str, Any]], list[str]]:
    """Each listed variant with its folder, config, quality and collected results (a
    same_as variant reads its twin's); and notes on variants without results."""
    from mixreplay.study.run_folder import variant_path

    entries, notes = [], []
    for v in _study_variants(run_dir):
        name = v["name"]
        source = variant_path(run_dir, v.get("same_as") or name)
        own = variant_path(run_dir, name)
        if not (own / STUDY_FILE).exists():
            notes.append(f"variant {name}: no folder (not run yet)")
            continue
        try:
            data = collect(source)
        except ReportError as e:
            notes.append(f"variant {name}: {e}")
            continue
        demos = read_stage(own, "demos") if stage_path(own, "demos").exists() else None
        config = read_json(own / STUDY_FILE, "study config", error=ReportError)["config"]
        entries.append({"name": name, "dir": own, "source": source, "config": config,
                        "overrides": v.get("overrides", {}), "same_as": v.get("same_as"),
                        "quality": (demos or {}).get("quality"), "data": data})
    return entries, notes


def write_variants_report(run_dir: str | Path) -> Path:
    """The report of a study with variants: each variant's own report (its curves, table
    and the four claims, in variants/NAME/report/), then run_dir/report/: the
    cross-variant table, every variant's verdicts and the two cross-variant claims, per
    evaluation policy (`variants_table*.md/.csv`, `claims_variants*.json`, report.md)."""
    run_dir = Path(run_dir)
    entries, notes = _variant_entries(run_dir)
    if not entries:
        raise ReportError(f"{run_dir}: no variant has a finished cell yet ("
                          + "; ".join(notes) + ")")
    for e in entries:
        if e["same_as"] is None:
            write_report(e["dir"])
    out = run_dir / "report"
    out.mkdir(parents=True, exist_ok=True)
    cfg = read_json(run_dir / STUDY_FILE, "study config", error=ReportError)["config"]
    headline = cfg.get("eval_policy", "deterministic")
    policies = sorted(set.intersection(*(set(e["data"]["policies"]) for e in entries)),
                      key=lambda pol: pol != headline)
    lines = ["# Study with variants", "",
             f"Run folder `{run_dir}`: the (p, seed) grid (ratios "
             f"{', '.join(f'{p:g}' for p in cfg['ratios'])}; {cfg['seeds']} seeds) once per "
             "variant, in `variants/NAME/` (each with its own report: learning curves, table, "
             "the paper's four claims). Shared by every variant: the self-exploration dataset, "
             "the evaluation layouts and their planner verdicts; demonstrations and mixed "
             "buffers by the variants that draw the same ones.", "",
             "| variant | overrides | demonstrations (success of their episodes) | "
             "cells | report |", "|---|---|---|---|---|"]
    for e in entries:
        over = ", ".join(f"{k} = {v!r}" for k, v in e["overrides"].items()) or "none"
        if e["same_as"]:
            over += f" (same settings as {e['same_as']}: its cells)"
        q = e["quality"] or {}
        demo = f"{_fmt(q.get('success_rate'))}%" if q else "n/a"
        rel = (e["source"] / "report" / "report.md").relative_to(run_dir)
        lines.append(f"| {e['name']} | {over} | {demo} | {len(e['data']['results'])} | "
                     f"[{rel}](../{rel}) |")
    budgets = [e for e in entries if e["config"].get("demo_budget") is not None]
    if budgets:
        lines += ["", "Demonstration budgets: a variant with demo_budget B draws its "
                  "demonstrations from the first B transitions of the dataset only, reused "
                  "after a full pass (" + "; ".join(
                      f"{e['name']}: B = {e['config']['demo_budget']}, at p=1 each used about "
                      f"{e['config']['buffer_size'] / e['config']['demo_budget']:.3g} times"
                      for e in budgets) + ")."]
    lines += [f"- {n}" for n in notes]
    lines.append("")
    for policy in policies:
        suffix = POLICIES[policy]
        # A variant with the same settings as another (same_as) is that one: listed
        # above, left out below.
        views = [{**e, "data": policy_view(e["data"], policy)} for e in entries
                 if not e["same_as"]]
        tables = {v["name"]: summary_table(v["data"]) for v in views}
        write_csv(out / f"variants_table{suffix}.csv",
                  [{"variant": n, **r} for n, rows in tables.items() for r in rows])
        table_md = variants_table(tables)
        atomic_write_bytes(out / f"variants_table{suffix}.md", table_md.encode())
        per_variant = {v["name"]: check_claims(v["data"]) for v in views}
        cross = [claim(views) for claim in VARIANT_CLAIMS]
        write_json(out / f"claims_variants{suffix}.json", {
            "cross_variant": [c.to_dict() for c in cross],
            "per_variant": {n: [c.to_dict() for c in cs] for n, cs in per_variant.items()}})
        figure = plot_variants(views, out / f"variants_success{suffix}.png")
        lines += [f"## {'Headline: ' if policy == headline else ''}{policy} policy", "",
                  f"![success per variant]({figure.name})", "",
                  "### Every variant x p", "", table_md,
                  "Learning curves per variant: "
                  + ", ".join(f"[{v['name']}](../{(v['source'] / 'report').relative_to(run_dir)}"
                              f"/success{suffix}.png)" for v in views), "",
                  "### The two claims across variants", "", *_claim_rows(cross)]
        claim_names = [c.claim for c in next(iter(per_variant.values()))]
        lines += ["", "### The paper's four claims in each variant", "",
                  "| variant | " + " | ".join(claim_names) + " |",
                  "|" + "---|" * (len(claim_names) + 1)]
        for n, cs in per_variant.items():
            lines.append(f"| {n} | " + " | ".join(
                ("**holds**" if c.holds else c.verdict) for c in cs) + " |")
        lines.append("")
    atomic_write_bytes(out / "report.md", "\n".join(lines).encode())
    return out / "report.md"
