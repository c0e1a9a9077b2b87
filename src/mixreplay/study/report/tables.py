"""The report's Markdown: the summary tables, the claims table and the lines on the set-up.
"""

from __future__ import annotations

import math
from collections.abc import Collection
from pathlib import Path
from typing import Any

from mixreplay.fileio import read_json
from mixreplay.study.report.claims import ClaimRecord, _fmt, decided
from mixreplay.study.report.loading import ReportError
from mixreplay.study.run_folder import STUDY_FILE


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
    # A task other than ObstacleNav: its mean return instead of the hard-disk columns.
    task = any("mean_return_final" in r for r in rows)
    cols = [("final success %", "success_rate_final", 1)]
    if physics:
        cols.append(("final success % (physics-solvable)", "success_rate_physics_final", 1))
    if task:
        cols.append(("final mean return", "mean_return_final", 1))
    else:
        cols.append(("final success % (hard-disk solvable)", "success_rate_solvable_final", 1))
    cols.append(("final mean steps", "mean_steps_final", 1))
    if physics:
        cols.append(("final steps / best known", "steps_over_best_final", 2))
    if not task:
        cols.append(("final steps / hard-disk bound", "steps_over_min_final", 2))
    cols += [("success AUC %", "success_rate_auc", 1), ("steps AUC", "mean_steps_auc", 1),
             ("volatility (pp)", "volatility", 1)]
    lines = ["| p | seeds | " + " | ".join(c[0] for c in cols) + " |",
             "|" + "---|" * (len(cols) + 2)]
    for r in rows:
        lines.append(f"| {r['p']:g} | {r['seeds']} | "
                     + " | ".join(_ci(r, key, nd) for _, key, nd in cols) + " |")
    return "\n".join(lines) + "\n"


CROSS_COLUMNS = (("final success %", "success_rate_final", 1),
                 ("success AUC %", "success_rate_auc", 1),
                 ("final mean steps", "mean_steps_final", 1),
                 ("volatility (pp)", "volatility", 1))
"""The cross-variant table's columns (means with 95% bootstrap intervals)."""


P_FREE_SHOWN = "any (not used)"
"""The p column of a variant whose mixing does not use p (`claims.uses_p`)."""


def variant_rows(tables: dict[str, list[dict[str, Any]]], p_free: Collection[str] = ()
                 ) -> list[tuple[str, str, dict[str, Any]]]:
    """The cross-variant table's rows as (variant, p shown, summary_table row): one per
    variant x p, and one for a variant in `p_free` (its mixing does not use p, so every
    p's cells are copies of one run per seed): its lowest p's row, p shown as
    P_FREE_SHOWN."""
    out = []
    for name, rows in tables.items():
        if name in p_free:
            out += [(name, P_FREE_SHOWN, r) for r in rows[:1]]
        else:
            out += [(name, f"{r['p']:g}", r) for r in rows]
    return out


def variants_table(tables: dict[str, list[dict[str, Any]]], p_free: Collection[str] = ()
                   ) -> str:
    """Markdown: one row per variant x p (tables: variant -> summary_table rows), one per
    variant in `p_free` (`variant_rows`), then a note naming those."""
    lines = ["| variant | p | seeds | " + " | ".join(c[0] for c in CROSS_COLUMNS) + " |",
             "|" + "---|" * (len(CROSS_COLUMNS) + 3)]
    for name, shown, r in variant_rows(tables, p_free):
        lines.append(f"| {name} | {shown} | {r['seeds']} | "
                     + " | ".join(_ci(r, key, nd) for _, key, nd in CROSS_COLUMNS) + " |")
    free = [n for n in tables if n in p_free]
    if free:
        names = ", ".join(free[:-1]) + " and " + free[-1] if len(free) > 1 else free[0]
        lines += ["", f"p {P_FREE_SHOWN}: {names} do not use the cell's p (a schedule sets "
                  "its own, priority finds its own), so each seed is run once and stands for "
                  "every swept p: one row per variant, and the paper's four claims, which "
                  "compare ratios, do not apply to them (not applicable below)."]
    return "\n".join(lines) + "\n"


def _claim_rows(claims: list[ClaimRecord]) -> list[str]:
    """The Markdown table of claims: header, then one row per claim. A claim the run
    could not test shows why (e.g. "not testable"), never "does not hold"."""
    rows = ["| claim | verdict | numbers | test |", "|---|---|---|---|"]
    for c in claims:
        rows.append(f"| {c.claim} | {verdict_words(c)} | {c.detail} | {c.test} |")
    return rows


def verdict_words(c: ClaimRecord) -> str:
    """The verdict as report.md shows it: **HOLDS**, **does not hold** (with the reason
    when the direction agreed), or, for a claim not tested (`claims.decided`), its verdict
    as it stands (e.g. "not testable", "tested across variants")."""
    if not decided(c):
        return c.verdict
    note = "" if c.verdict in ("holds", "does not hold") else f" ({c.verdict})"
    return f"**{'HOLDS' if c.holds else 'does not hold'}**{note}"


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
    commit = f"commit {prov['commit']}, " if prov.get("commit") else ""
    return [f"- made by mixreplay {prov.get('package_version')} ({commit}source digest "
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
