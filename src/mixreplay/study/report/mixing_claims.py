"""The three claims tested across the mixing axis's variants (`MIXING_CLAIMS`).

Variants that differ only in how the sources are mixed (`mixing`, its `[schedule]` and
`[priority]` tables; study.variants' `mixing` axis) are compared with the statistics of
the paper's claims (`report.claims`, ALPHA). A constant-p variant is one with mixing
'buffer', 'batch-exact' or 'batch-bernoulli'; each of its (variant, p) pairs is a
candidate "constant p". Schedule and priority cells do not use their p, so their
cells at the lowest swept p stand for them.

7. "a schedule beats the best constant p": per seed, the success AUC of a schedule
   variant against that of the constant p with the highest mean success AUC, over the
   first half of training and over the whole of it (the best constant chosen per
   measure). Holds if some schedule is above the best constant on both, each by a
   one-sided Welch t-test at p < ALPHA.
8. "priority finds the best constant p by itself": the priority variant's realised
   demonstration fraction per seed (the mean over its training batches,
   `train_demo_fraction`) against the constant p of highest mean success AUC. Holds if
   the fraction's 95% bootstrap interval lies within half the distance from that p to
   the nearest other swept ratio (closer to the best p than to any other).
9. "symmetric sampling differs from the buffer mixture at the same p": per seed, the
   success AUC of batch-exact against buffer at p = 0.5 (RLPD's symmetric sampling
   against the paper's buffer-level mixture), a two-sided Welch t-test; holds (they
   differ) at p < ALPHA. The other shared ratios are shown.

Each is "not testable" when the run lacks the variants it needs.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from mixreplay.study.report.claims import ALPHA, ClaimRecord, _fmt, _verdict
from mixreplay.study.report.statistics import (
    _auc,
    _first_half_auc,
    _nanmean,
    _welch,
    bootstrap_ci,
)

SCHEDULE_CLAIM = "a schedule beats the best constant p"
PRIORITY_CLAIM = "priority finds the best constant p by itself"
SYMMETRIC_CLAIM = "symmetric sampling differs from the buffer mixture at the same p"
CONSTANT_MIXINGS = ("buffer", "batch-exact", "batch-bernoulli")
"""Mixings at a constant p (the cell's)."""
_MIXING_FIELDS = ("mixing", "schedule", "priority", "batch_mixing")
"""The fields in which mixing variants differ."""
_MEASURES = {"first-half": _first_half_auc, "whole": _auc}


def _mixing_of(v: dict[str, Any]) -> str:
    from mixreplay.study.config import StudyConfig

    return StudyConfig.from_dict(v["config"]).mixing_mode()


def _mixing_group(variants: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The largest set of variants equal outside the mixing fields (their own group)."""
    from mixreplay.study.config import SWEEP_FIELDS, StudyConfig

    groups: dict[str, list[dict[str, Any]]] = {}
    for v in variants:
        if "config" not in v:
            continue
        fp = StudyConfig.from_dict(v["config"]).fingerprint(exclude=(*_MIXING_FIELDS,
                                                                     *SWEEP_FIELDS))
        groups.setdefault(repr(sorted(fp.items())), []).append(v)
    return max(groups.values(), key=len) if groups else []


def _per_seed(v: dict[str, Any], p: float, measure: str) -> dict[int, float]:
    d = v["data"]["by_p"][p]
    values = _MEASURES[measure](d["success_rate"], v["data"]["episodes"])
    return {int(s): float(x) for s, x in zip(d["seeds"], values, strict=True)}


def _values(v: dict[str, Any], p: float, measure: str) -> np.ndarray:
    return np.asarray(list(_per_seed(v, p, measure).values()))


def _best_constant(constants: list[dict[str, Any]], measure: str
                   ) -> tuple[str, float, np.ndarray]:
    """(variant, p, per-seed values) of the constant p with the highest mean."""
    best = max(((v, p) for v in constants for p in v["data"]["by_p"]),
               key=lambda vp: _nanmean(_values(vp[0], vp[1], measure)))
    return best[0]["name"], best[1], _values(best[0], best[1], measure)


def _first_p(v: dict[str, Any]) -> float:
    return min(v["data"]["by_p"])


def _names(variants: list[dict[str, Any]]) -> str:
    return ", ".join(v["name"] for v in variants) or "none"


def claim_schedule_beats_constant(variants: list[dict[str, Any]]) -> ClaimRecord:
    """Claim 7 (see above). `variants` as in `variant_claims.claim_quality_speedup`."""
    title = SCHEDULE_CLAIM
    group = _mixing_group(variants)
    schedules = [v for v in group if _mixing_of(v) == "schedule"]
    constants = [v for v in group if _mixing_of(v) in CONSTANT_MIXINGS]
    if not schedules or not constants:
        return ClaimRecord(title, False, "not testable", "", {},
                           "needs a schedule variant and a constant-p variant (buffer, "
                           "batch-exact or batch-bernoulli) with otherwise equal settings, "
                           f"e.g. --variants schedule,buffer (this run: {_names(variants)})")
    numbers: dict[str, Any] = {}
    outcome = []
    for s in schedules:
        entry: dict[str, Any] = {"schedule": s["config"].get("schedule")}
        ok = True
        for measure in _MEASURES:
            name, p, best = _best_constant(constants, measure)
            mine = _values(s, _first_p(s), measure)
            p_value = _welch(mine, best, "greater")
            direction = _nanmean(mine) > _nanmean(best)
            holds, verdict = _verdict(direction, p_value)
            ok = ok and holds
            entry[measure] = {"best_constant": {"variant": name, "p": p},
                              "mean_auc": _nanmean(mine), "best_mean_auc": _nanmean(best),
                              "p_value": p_value, "verdict": verdict}
        numbers[s["name"]] = entry
        outcome.append((ok, s["name"], entry))
    winner = next((o for o in outcome if o[0]), None)
    shown = winner or max(outcome, key=lambda o: o[2]["whole"]["mean_auc"])
    failed = [shown[2][m]["verdict"] for m in _MEASURES if shown[2][m]["verdict"] != "holds"]
    verdict = "holds" if winner else failed[0]
    words = "; ".join(
        f"{n}: {m} AUC {_fmt(e[m]['mean_auc'])} vs best constant {e[m]['best_constant']['variant']}"
        f" at p={e[m]['best_constant']['p']:g} {_fmt(e[m]['best_mean_auc'])} (p = "
        f"{_fmt(e[m]['p_value'], 3)})" for _, n, e in outcome for m in _MEASURES)
    return ClaimRecord(
        title, winner is not None, verdict,
        test=("per seed, success AUC of each schedule variant against the constant p (any "
              "buffer / batch-exact / batch-bernoulli variant, any swept p) of highest mean "
              "AUC, over the first half and over the whole of training; one-sided Welch "
              f"t-tests, holds if some schedule is above on both at p < {ALPHA}"),
        numbers=numbers, detail=words)


def claim_priority_finds_best_p(variants: list[dict[str, Any]]) -> ClaimRecord:
    """Claim 8 (see above)."""
    title = PRIORITY_CLAIM
    group = _mixing_group(variants)
    priorities = [v for v in group if _mixing_of(v) == "priority"]
    constants = [v for v in group if _mixing_of(v) in CONSTANT_MIXINGS]
    ratios = sorted({p for v in constants for p in v["data"]["by_p"]})
    if not priorities or not constants or len(ratios) < 2:
        return ClaimRecord(title, False, "not testable", "", {},
                           "needs a priority variant and a constant-p variant with 2 or more "
                           "swept ratios and otherwise equal settings, e.g. --variants "
                           f"priority,buffer (this run: {_names(variants)})")
    name, best_p, _ = _best_constant(constants, "whole")
    others = [abs(r - best_p) for r in ratios if r != best_p]
    half = min(others) / 2
    v = priorities[0]
    p0 = _first_p(v)
    fractions = np.asarray([r["train_demo_fraction"] for r in v["data"]["results"]
                            if float(r["p"]) == p0 and r.get("train_demo_fraction") is not None],
                           float)
    if fractions.size == 0:
        return ClaimRecord(title, False, "not testable", "", {},
                           f"variant {v['name']}: no realised demonstration fraction logged")
    mean, lo, hi = bootstrap_ci(fractions)
    direction = abs(mean - best_p) <= half
    within = bool(math.isfinite(lo) and best_p - half <= lo and hi <= best_p + half)
    if not direction:
        verdict = "does not hold"
    elif fractions.size < 2 or not math.isfinite(lo):
        verdict = "direction agrees, not testable (too few seeds)"
    else:
        verdict = "holds" if within else "direction agrees, interval wider than the margin"
    return ClaimRecord(
        title, verdict == "holds", verdict,
        test=("the priority variant's realised demonstration fraction per seed (mean over "
              "its training batches) against the constant p of highest mean success AUC; "
              "holds if its 95% bootstrap interval lies within half the distance from that "
              "p to the nearest other swept ratio"),
        numbers={"variant": v["name"], "fractions": fractions.tolist(), "mean": mean,
                 "ci": [lo, hi], "best_constant": {"variant": name, "p": best_p},
                 "margin": half},
        detail=(f"{v['name']} realised demonstration fraction {mean:.3f} (95% CI "
                f"{_fmt(lo, 3)} to {_fmt(hi, 3)}); best constant p = {best_p:g} ({name}); "
                f"margin +-{half:.3f}"))


def claim_symmetric_differs(variants: list[dict[str, Any]]) -> ClaimRecord:
    """Claim 9 (see above)."""
    title = SYMMETRIC_CLAIM
    group = _mixing_group(variants)
    exact = [v for v in group if _mixing_of(v) == "batch-exact"]
    buffer = [v for v in group if _mixing_of(v) == "buffer"]
    if not exact or not buffer or 0.5 not in exact[0]["data"]["by_p"] \
            or 0.5 not in buffer[0]["data"]["by_p"]:
        return ClaimRecord(title, False, "not testable", "", {},
                           "needs a batch-exact and a buffer variant with otherwise equal "
                           "settings, both with p=0.5, e.g. --variants batch-exact,buffer "
                           f"(this run: {_names(variants)})")
    e, b = exact[0], buffer[0]
    shared = sorted(set(e["data"]["by_p"]) & set(b["data"]["by_p"]))
    per_p = {}
    for p in shared:
        x, y = _values(e, p, "whole"), _values(b, p, "whole")
        per_p[p] = {"batch_exact_auc": _nanmean(x), "buffer_auc": _nanmean(y),
                    "p_value": _welch(x, y, "two-sided")}
    p_value = per_p[0.5]["p_value"]
    if not math.isfinite(p_value):
        holds, verdict = False, "not testable (too few seeds)"
    elif p_value < ALPHA:
        holds, verdict = True, "holds (they differ)"
    else:
        holds, verdict = False, f"no difference found (p = {p_value:.3f} >= {ALPHA})"
    return ClaimRecord(
        title, holds, verdict,
        test=("per seed, success AUC over training of batch-exact (round(p x batch) "
              "demonstrations per batch) against buffer (the paper's mixed buffer) at "
              f"p = 0.5; two-sided Welch t-test, holds (they differ) at p < {ALPHA}; the "
              "other shared ratios are shown"),
        numbers={"variants": [e["name"], b["name"]],
                 "per_p": {f"{p:g}": d for p, d in per_p.items()}, "p_value": p_value},
        detail="; ".join(f"p={p:g}: batch-exact {_fmt(d['batch_exact_auc'])} vs buffer "
                         f"{_fmt(d['buffer_auc'])} (p = {_fmt(d['p_value'], 3)})"
                         for p, d in per_p.items()))


MIXING_CLAIMS = (claim_schedule_beats_constant, claim_priority_finds_best_p,
                 claim_symmetric_differs)
"""The three claims tested across the mixing axis's variants."""
