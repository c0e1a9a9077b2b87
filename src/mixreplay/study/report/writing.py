"""Writing run_dir/report/: report.md with its figures, tables and claims per policy.

`write_report` for a one-grid study; `write_variants_report` for a study with variants
(each variant's own report, then the cross-variant one).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from mixreplay.agent.ddpg import LearnerConfig
from mixreplay.fileio import atomic_write_bytes, read_json, write_csv, write_json
from mixreplay.study.report.claims import ClaimRecord, _fmt, check_claims, uses_p
from mixreplay.study.report.figures import plot_metric, plot_variants
from mixreplay.study.report.loading import (
    ALL_METRICS,
    FINAL_WINDOW,
    NO_SUCCESS_RULE,
    POLICIES,
    MismatchedCellError,
    ReportError,
    _source_mismatch,
    collect,
    policy_view,
    study_variants,
)
from mixreplay.study.report.mixing_claims import MIXING_CLAIMS
from mixreplay.study.report.statistics import summary_table
from mixreplay.study.report.tables import (
    P_FREE_SHOWN,
    _claim_rows,
    _layout_lines,
    _provenance_lines,
    axis_lines,
    markdown_table,
    variant_rows,
    variants_table,
)
from mixreplay.study.report.variant_claims import VARIANT_CLAIMS, _cross_variant_claims_here
from mixreplay.study.run_folder import STUDY_FILE, read_stage, stage_path
from mixreplay.tasks.obstacle_nav.episodes_report import episodes_section, start_replays


def _policy_section(data: dict[str, Any], policy: str, out: Path, headline: bool
                    ) -> tuple[list[str], list[ClaimRecord]]:
    """Figures, table and claims of one evaluation policy; its report.md lines."""
    view = policy_view(data, policy)
    suffix = POLICIES[policy]
    task = not _is_obstacle_nav(data["config"])
    figures = {m: plot_metric(view, m, out / fname.replace(".png", f"{suffix}.png"))
               for m, (_, fname) in ALL_METRICS.items()
               if m in view["by_p"][next(iter(view["by_p"]))]
               and not (task and m in ORACLE_METRICS)
               and any(np.isfinite(d[m]).any() for d in view["by_p"].values())}
    rows = summary_table(view)
    write_csv(out / f"table{suffix}.csv", rows)
    table_md = markdown_table(rows)
    atomic_write_bytes(out / f"table{suffix}.md", table_md.encode())
    claims = check_claims(view) + _cross_variant_claims_here(out.parent)
    what = ("softmax(logits), no noise" if policy == "deterministic" else
            "the Gumbel-softmax sample, seeded per layout: openai/maddpg's acting function, "
            "so the policy the paper's figures show")
    if task and _box_actions(data["config"]):
        what = ("the actor's action, no noise" if policy == "deterministic" else
                "the actor's action with its Gaussian exploration noise, seeded per episode")
    lines = [f"## {'Headline: ' if headline else ''}{policy} policy ({what})", "",
             "### Learning curves", ""]
    for m, path in figures.items():
        lines += [f"![{ALL_METRICS[m][0]}]({path.name})", ""]
    lines += ["### Final values and area under the curve", "", table_md,
              "### The paper's claims", "", *_claim_rows(claims), ""]
    write_json(out / f"claims{suffix}.json", [c.to_dict() for c in claims])
    return lines, claims


ORACLE_METRICS = ("success_rate_solvable", "steps_over_min")
"""Metrics of ObstacleNav's hard-disk oracle (a task without one: equal to success_rate,
or none)."""


def _box_actions(cfg: dict[str, Any]) -> bool:
    from mixreplay.tasks.registry import get_task

    task = get_task(cfg["env"], success=cfg.get("success"), max_steps=cfg.get("max_steps"))
    return task.spec.action.kind == "box"


def _is_obstacle_nav(cfg: dict[str, Any]) -> bool:
    from mixreplay.study.config import default_task

    return default_task(cfg)


def _task_lines(cfg: dict[str, Any]) -> list[str]:
    """The task's line: its id, kind, episode limit and success rule."""
    from mixreplay.study.report.loading import _max_steps
    from mixreplay.tasks.registry import get_task

    spec = get_task(cfg["env"], success=cfg.get("success"), max_steps=cfg.get("max_steps")).spec
    kind = "JAX-native" if spec.kind == "jax" else "Gymnasium, stepped on the host"
    return [f"- task: **{spec.id}** ({kind}; {spec.action.kind} actions of width "
            f"{spec.action.dim}; episodes of at most {_max_steps(cfg)} steps); a success: "
            f"{spec.success.describe()}"]


def _shown(value: Any) -> str:
    return repr(value) if isinstance(value, str) else str(value)


def write_report(run_dir: str | Path) -> Path:
    """Write run_dir/report/ (figures, tables, claims per policy, report.md); returns
    report.md. A study with variants gets the cross-variant report
    (`write_variants_report`)."""
    run_dir = Path(run_dir)
    if study_variants(run_dir):
        return write_variants_report(run_dir)
    data = collect(run_dir)
    out = run_dir / "report"
    out.mkdir(parents=True, exist_ok=True)
    cfg = data["config"]
    headline = cfg.get("eval_policy", "deterministic")
    policies = sorted(data["policies"], key=lambda pol: pol != headline)
    if not policies:
        raise ReportError(f"{run_dir}: the results hold no evaluation metrics")

    # The episodes section's replays run in the background while the rest is made.
    replays = start_replays(run_dir, data, headline) if _is_obstacle_nav(cfg) else None
    expected = len(cfg["ratios"]) * cfg["seeds"]
    stages = {n: read_stage(run_dir, n) for n in ("demos", "exploration", "eval_layouts")
              if stage_path(run_dir, n).exists()}
    lines = ["# Demonstration-ratio study", ""]
    lines.append(f"Run folder `{run_dir}`; {len(data['results'])} of {expected} cells finished.")
    lines.append("")
    if not _is_obstacle_nav(cfg):
        lines += _task_lines(cfg)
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
    if "eval_layouts" in stages and _is_obstacle_nav(cfg):
        lines += _layout_lines(stages["eval_layouts"], headline)
    elif "eval_layouts" in stages:
        lines.append(f"- evaluation: {len(stages['eval_layouts']['seeds'])} fixed episodes "
                     f"(their reset seeds are disjoint from training's), both policies "
                     f"(headline: {headline})")
    lines += axis_lines(cfg, run_dir)
    lines += _provenance_lines(run_dir)
    if data["study_json_disagrees"]:
        lines.append("- **warning**: study.json does not describe what the finished cells ran ("
                     + "; ".join(f"{k}: study.json {_shown(said)}, the cells {_shown(ran)}"
                                 for k, said, ran in data["study_json_disagrees"])
                     + "): this report describes the cells, from their result.json "
                     "fingerprints")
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
    # Where and how the agent fails: the final checkpoints' episodes replayed and drawn
    # (ObstacleNav's layouts, oracle and planner).
    if _is_obstacle_nav(cfg):
        lines += episodes_section(run_dir, data, out, headline, replays=replays)
    atomic_write_bytes(out / "report.md", "\n".join(lines).encode())
    return out / "report.md"


def _variant_entries(run_dir: Path) -> tuple[list[dict[str, Any]], list[str]]:
    """Each listed variant with its folder, config, quality and collected results (a
    same_as variant reads its twin's); and notes on variants without results."""
    from mixreplay.study.run_folder import variant_path

    entries, notes = [], []
    for v in study_variants(run_dir):
        name = v["name"]
        source = variant_path(run_dir, v.get("same_as") or name)
        own = variant_path(run_dir, name)
        if not (own / STUDY_FILE).exists():
            notes.append(f"variant {name}: no folder (not run yet)")
            continue
        try:
            data = collect(source)
        except MismatchedCellError:
            raise  # never left out quietly: the report refuses
        except ReportError as e:
            notes.append(f"variant {name}: {e}")
            continue
        demos = read_stage(own, "demos") if stage_path(own, "demos").exists() else None
        config = read_json(own / STUDY_FILE, "study config", error=ReportError)["config"]
        config = {**config, **data["cells_settings"]}  # what its cells ran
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
        p_free = [v["name"] for v in views if not uses_p(v["config"])]
        write_csv(out / f"variants_table{suffix}.csv",
                  [{"variant": n, **r, "p": r["p"] if n not in p_free else P_FREE_SHOWN}
                   for n, _, r in variant_rows(tables, p_free)])
        table_md = variants_table(tables, p_free)
        atomic_write_bytes(out / f"variants_table{suffix}.md", table_md.encode())
        per_variant = {v["name"]: check_claims(v["data"]) for v in views}
        cross = [claim(views) for claim in VARIANT_CLAIMS]
        mixing = [claim(views) for claim in MIXING_CLAIMS]
        write_json(out / f"claims_variants{suffix}.json", {
            "cross_variant": [c.to_dict() for c in cross],
            "mixing_axis": [c.to_dict() for c in mixing],
            "per_variant": {n: [c.to_dict() for c in cs] for n, cs in per_variant.items()}})
        figure = plot_variants(views, out / f"variants_success{suffix}.png")
        lines += [f"## {'Headline: ' if policy == headline else ''}{policy} policy", "",
                  f"![success per variant]({figure.name})", "",
                  "### Every variant x p", "", table_md,
                  "Learning curves per variant: "
                  + ", ".join(f"[{v['name']}](../{(v['source'] / 'report').relative_to(run_dir)}"
                              f"/success{suffix}.png)" for v in views), "",
                  "### The two claims across variants", "", *_claim_rows(cross), "",
                  "### The mixing axis's claims", "", *_claim_rows(mixing)]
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
