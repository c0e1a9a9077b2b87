"""The paper's four claims, each tested on one grid's results (`check_claims`).

The claims and their tests are `CLAIM_TESTS` below (`mixreplay report --help` shows it).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from mixreplay.study.report.loading import FINAL_WINDOW
from mixreplay.study.report.statistics import (
    _auc,
    _episodes_to_threshold,
    _final_of,
    _finite_mean,
    _first_half_auc,
    _nanmean,
    _volatility,
    _welch,
    interpolated_episodes_to_threshold,
)

CLAIM_TESTS = """\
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

Under a mixing that does not use the cell's p (schedule, priority) the four are "not
applicable": every p's cells are copies of one run per seed.
"""
"""The claims and how each is tested (the second half of `mixreplay report --help`)."""
ALPHA = 0.05
"""Significance level of the claim tests."""
SIMILAR_MARGIN = 10.0
"""Largest difference of final success (percentage points) still called similar."""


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


def decided(claim: ClaimRecord) -> bool:
    """True if the claim was tested and the test gave a verdict (holds, or does not hold:
    the wrong direction, or the right one without significance); False if it could not be
    tested in this run (missing ratios, axes, seeds or learning), whatever `holds` says."""
    return (claim.holds or claim.verdict == "does not hold"
            or claim.verdict.startswith("direction agrees, not significant"))


def _not_testable(title: str, need: list[float], have: set[float]) -> ClaimRecord:
    return ClaimRecord(title, False, "not testable", "", {},
                       f"needs ratios {need} in the sweep (have {sorted(have)})")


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


NOT_APPLICABLE = "not applicable (this variant does not use p)"
"""The verdict of the four claims where the mixing does not use the cell's p."""


def uses_p(config: dict[str, Any]) -> bool:
    """False if the study's mixing does not use the cell's p (config.P_FREE_MIXINGS: a
    schedule sets its own, priority finds its own); its cells are run once per seed and
    copied to every swept p, so the ratios are one run under several names."""
    from mixreplay.study.config import AXIS_DEFAULTS, P_FREE_MIXINGS

    return config.get("mixing", AXIS_DEFAULTS["mixing"]) not in P_FREE_MIXINGS


def check_claims(data: dict[str, Any]) -> list[ClaimRecord]:
    """The paper's four claims, each with test, numbers, verdict (see the module docstring).
    Where the mixing does not use p (`uses_p`) each is NOT_APPLICABLE: comparing copies
    of one run at two ratios would test nothing."""
    claims = [claim(data) for claim in CLAIMS]
    if "config" in data and not uses_p(data["config"]):
        mixing = data["config"].get("mixing")
        return [ClaimRecord(c.claim, False, NOT_APPLICABLE, "", {},
                            f"mixing {mixing!r} does not use the cell's p: every p's cells "
                            "are copies of one run per seed, so comparing ratios tests "
                            "nothing (the mixing axis's claims test this variant)")
                for c in claims]
    return claims
