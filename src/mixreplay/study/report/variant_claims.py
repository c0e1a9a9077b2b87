"""The two claims tested across a study's variants (`VARIANT_CLAIMS`).

A study with variants (study.variants) runs the (p, seed) grid once per variant. Two
more claims are tested across them, with the same statistics as the paper's four
(`report.claims`):

5. "demonstration quality drives the speed-up of p=1": among variants that differ only
   in their demonstrations (demonstrator, or --demos dataset, or demo_transitions), the
   speed-up of p=1 per seed is the success AUC over the first half of training at p=1
   minus that at p=0 (same seed: the same initial networks). A demonstration set's
   quality is its own episodes' success rate (ties: fewer mean steps is better). Holds
   if the best demonstrations give a larger speed-up than the worst (one-sided Welch
   t-test, p < ALPHA) and, with 3 or more quality levels, the mean speed-ups rise with
   quality (Spearman rank correlation > 0; its one-sided p is shown).
6. "action mismatch explains the mixed-ratio dip": among variants that differ only in
   `alignment`, the dip of p=0.5 per seed is the mean success AUC of p=0 and p=1 minus
   that of p=0.5 (> 0: p=0.5 below the pure ratios). Holds if the dip is present as
   recorded (one-sided one-sample t-test, dip > 0) and smaller under every other
   alignment mode in the run (one-sided Welch t-tests), all at p < ALPHA. The same is
   shown for the volatility excess of p=0.5 (its volatility minus the mean of p=0's and
   p=1's), which does not decide the verdict.

In a one-grid report both are listed as not testable (`_cross_variant_claims_here`).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from mixreplay.fileio import read_json
from mixreplay.study.report.claims import ALPHA, ClaimRecord, _fmt, _verdict
from mixreplay.study.report.loading import ReportError
from mixreplay.study.report.statistics import (
    _auc,
    _first_half_auc,
    _nanmean,
    _one_sample,
    _volatility,
    _welch,
)
from mixreplay.study.run_folder import STUDY_FILE

QUALITY_CLAIM = "demonstration quality drives the speed-up of p=1"
ALIGNMENT_CLAIM = "action mismatch explains the mixed-ratio dip"
_DEMO_FIELDS = ("demonstrator", "demos", "demo_transitions")
"""The fields in which quality variants differ (their demonstration sets)."""


def _seed_values(d: dict[str, Any], values: np.ndarray) -> dict[int, float]:
    return {int(s): float(v) for s, v in zip(d["seeds"], values, strict=True)}


def _paired(a: dict[int, float], b: dict[int, float]) -> tuple[np.ndarray, np.ndarray]:
    seeds = sorted(set(a) & set(b))
    return np.asarray([a[s] for s in seeds]), np.asarray([b[s] for s in seeds])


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
