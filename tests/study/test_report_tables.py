"""The report's text as numbers: the Markdown tables read back cell by cell against the
rows they render, the claims table's verdict column, the lines describing the
evaluation layouts, the study's axes, its provenance and allowed source mismatches, and
`mixreplay report`'s exit code on a folder it cannot report. In memory or on one small
study.json: no figures."""

from __future__ import annotations

import argparse
import math

import numpy as np
import pytest

from mixreplay.fileio import write_json
from mixreplay.study import report
from mixreplay.study.report import ClaimRecord, markdown_table, summary_table, variants_table
from mixreplay.study.report import cli as report_cli
from mixreplay.study.report.claims import decided
from mixreplay.study.report.loading import _source_mismatch
from mixreplay.study.report.tables import _ci, _claim_rows, _layout_lines, _provenance_lines

EPISODES = np.array([100.0, 200.0, 300.0, 400.0])


def _by_p(success, steps, physics=False):
    s, st = np.asarray(success, float), np.asarray(steps, float)
    d = {"seeds": list(range(len(s))), "success_rate": s, "mean_steps": st,
         "success_rate_solvable": s / 0.8, "steps_over_min": st / 10}
    if physics:
        d.update(success_rate_physics=s / 0.9, steps_over_best=st / 12)
    return d


def _data(physics=False):
    return {"config": {}, "episodes": EPISODES, "by_p": {
        0.0: _by_p([[0, 10, 20, 30], [0, 20, 40, 50]], [[30] * 4, [32] * 4], physics),
        1.0: _by_p([[50, 60, 70, 80]], [[20] * 4], physics)}}


def _cells(md):
    """The Markdown table as (header, rows of cells)."""
    lines = md.strip().split("\n")
    split = lambda line: [c.strip() for c in line.strip("|").split("|")]  # noqa: E731
    header = split(lines[0])
    assert lines[1] == "|" + "---|" * len(header)  # a separator cell per column
    return header, [split(line) for line in lines[2:]]


def _shown(row, key, nd):
    """How a mean and its interval should read: 'm [lo, hi]', just 'm' without one."""
    m, lo, hi = row[key], row[f"{key}_lo"], row[f"{key}_hi"]
    if not math.isfinite(lo):
        return f"{m:.{nd}f}"
    return f"{m:.{nd}f} [{lo:.{nd}f}, {hi:.{nd}f}]"


COLUMNS = [("final success %", "success_rate_final", 1),
           ("final success % (hard-disk solvable)", "success_rate_solvable_final", 1),
           ("final mean steps", "mean_steps_final", 1),
           ("final steps / hard-disk bound", "steps_over_min_final", 2),
           ("success AUC %", "success_rate_auc", 1), ("steps AUC", "mean_steps_auc", 1),
           ("volatility (pp)", "volatility", 1)]
PHYSICS = {"final success % (physics-solvable)": ("success_rate_physics_final", 1, 1),
           "final steps / best known": ("steps_over_best_final", 2, 4)}
"""The physics columns: key, digits, and where they go among COLUMNS."""


@pytest.mark.parametrize("physics", [False, True])
def test_markdown_table_reads_back_as_the_rows(physics):
    rows = summary_table(_data(physics))
    header, cells = _cells(markdown_table(rows))
    cols = list(COLUMNS)
    if physics:  # after final success and after final mean steps
        for label, (key, nd, at) in PHYSICS.items():
            cols.insert(at, (label, key, nd))
    assert header == ["p", "seeds", *[c[0] for c in cols]]
    assert [r[:2] for r in cells] == [["0", "2"], ["1", "1"]]
    for row, line in zip(rows, cells, strict=True):
        assert line[2:] == [_shown(row, key, nd) for _, key, nd in cols]
    # by hand: p=0's final success is the mean of (10+20+30)/3 and (20+40+50)/3, the one
    # seed of p=1 has no interval, and its steps / bound has two digits
    assert cells[0][2].startswith("28.3 [") and cells[1][2] == "70.0"
    assert cells[1][header.index("final steps / hard-disk bound")] == "2.00"


def test_interval_cells():
    row = {"m": 12.345, "m_lo": 10.0, "m_hi": 14.25}
    assert _ci(row, "m") == "12.3 [10.0, 14.2]"
    assert _ci(row, "m", 2) == "12.35 [10.00, 14.25]"
    assert _ci({**row, "m_lo": math.nan}, "m") == "12.3"  # one seed: no interval
    assert _ci({**row, "m_lo": None}, "m", 2) == "12.35"
    assert _ci({**row, "m": math.nan}, "m") == "n/a"
    assert _ci({**row, "m": None}, "m") == "n/a"


def test_variants_table_reads_back_as_each_variants_rows():
    tables = {"expert": summary_table(_data()), "noisy": summary_table(_data(True))}
    header, cells = _cells(variants_table(tables))
    cols = [("final success %", "success_rate_final", 1), ("success AUC %", "success_rate_auc", 1),
            ("final mean steps", "mean_steps_final", 1), ("volatility (pp)", "volatility", 1)]
    assert header == ["variant", "p", "seeds", *[c[0] for c in cols]]
    want = [[name, f"{r['p']:g}", str(r["seeds"]), *[_shown(r, k, nd) for _, k, nd in cols]]
            for name, rows in tables.items() for r in rows]
    assert cells == want and len(cells) == 4


def test_variants_table_gives_a_variant_without_p_one_row():
    # "anneal" does not use p: its rows are copies, so it gets its lowest p's row once,
    # p shown as "any (not used)", and a note under the table names it
    tables = {"expert": summary_table(_data()), "anneal": summary_table(_data(True)),
              "priority": summary_table(_data())}
    md = variants_table(tables, p_free=["anneal", "priority"])
    table, note = md.rstrip("\n").split("\n\n")
    header, cells = _cells(table)
    cols = [c for _, c, _ in report.CROSS_COLUMNS]
    assert [r[:3] for r in cells] == [["expert", "0", "2"], ["expert", "1", "1"],
                                      ["anneal", "any (not used)", "2"],
                                      ["priority", "any (not used)", "2"]]
    first = tables["anneal"][0]
    assert cells[2][3:] == [_shown(first, k, nd) for k, (_, _, nd) in
                            zip(cols, report.CROSS_COLUMNS, strict=True)]
    assert cells[2][4] == "21.7 [15.0, 28.3]"  # success AUC of p=0, by hand below
    # trapezoid over episodes 100..400 / 300: seed 0 (0, 10, 20, 30) 15, seed 1
    # (0, 20, 40, 50) 85 / 3
    assert first["success_rate_auc"] == pytest.approx((15 + 85 / 3) / 2)
    assert note == ("p any (not used): anneal and priority do not use the cell's p (a schedule "
                    "sets its own, priority finds its own), so each seed is run once and "
                    "stands for every swept p: one row per variant, and the paper's four "
                    "claims, which compare ratios, do not apply to them (not applicable "
                    "below).")
    assert variants_table(tables) == variants_table(tables, p_free=["other"])  # p used: no note
    assert len(_cells(variants_table(tables))[1]) == 6


def test_claims_table_verdict_column():
    recs = [ClaimRecord("a", True, "holds", "t1", {}, "d1"),
            ClaimRecord("b", False, "does not hold", "t2", {}, "d2"),
            ClaimRecord("c", False, "not testable", "", {}, "needs p=0.5"),
            ClaimRecord("d", False, "direction agrees, not significant (p = 0.060 >= 0.05)",
                        "t4", {}, "d4"),
            ClaimRecord("e", False, "direction agrees, not testable (too few seeds)", "t5", {},
                        "d5"),
            ClaimRecord("f", False, "not testable (no learning: final success is 0 for p=0 or "
                        "p=1)", "t6", {}, "d6"),
            ClaimRecord("g", False, "tested across variants", "", {}, "in ../../report")]
    assert _claim_rows(recs) == [
        "| claim | verdict | numbers | test |", "|---|---|---|---|",
        "| a | **HOLDS** | d1 | t1 |",
        "| b | **does not hold** | d2 | t2 |",
        "| c | not testable | needs p=0.5 |  |",
        "| d | **does not hold** (direction agrees, not significant (p = 0.060 >= 0.05)) | "
        "d4 | t4 |",
        "| e | direction agrees, not testable (too few seeds) | d5 | t5 |",
        "| f | not testable (no learning: final success is 0 for p=0 or p=1) | d6 | t6 |",
        "| g | tested across variants | in ../../report |  |"]
    # a verdict is "does not hold" only where the test was made and failed
    assert [decided(c) for c in recs] == [True, True, False, True, False, False, False]


def test_layout_lines_count_the_solvable_layouts():
    solvable = [True, False, True, True, True, False, True, True]  # 6 of 8
    assert _layout_lines({"solvable": solvable}, "sampled") == [
        "- evaluation: 8 fixed layouts, both policies (headline: sampled); 6 (75%) solvable "
        "by the hard-disk oracle (no physics planner verdicts in this run folder)"]
    solvable += [True] * 3 + [False]  # 9 of 12
    physics = [True, False, False, True, True, False, False, True, True, True, True, False]
    assert _layout_lines({"solvable": solvable, "physics_solved": physics},
                                "deterministic") == [  # 7 of 12 = 58.3%
        "- evaluation: 12 fixed layouts, both policies (headline: deterministic); 9 (75%) "
        "solvable by the hard-disk oracle, 7 (58%) solvable under the env's own physics (the "
        "planner's key sequences replay to success in `core.step`): a trained agent's success "
        "ceiling is therefore 58%, against the paper's ~60% and its 'sometimes there was no "
        "path to the goal'"]


def test_axis_lines(tmp_path):
    assert report.axis_lines({"demonstrator": "path", "demo_budget": None,
                              "alignment": "as-recorded", "demos": None}) == []
    assert report.axis_lines({}) == []  # an older run folder: the defaults
    cfg = {"demos": None, "demonstrator": "noisy", "demo_budget": 500, "buffer_size": 2000,
           "alignment": "nearest-key"}
    assert report.axis_lines(cfg) == [
        "- demonstrations recorded by the **noisy** demonstrator",
        "- demonstration budget: the mixture draws from the first **500** demonstration "
        "transitions only, reused after a full pass (a buffer of 2000 slots at p=1 uses each "
        "about 4 times)",
        "- action alignment **nearest-key**: the self-exploration actions replaced by the "
        "nearest keyboard action before training (data.alignment)"]
    # a dataset given with --demos: no demonstrator line; canonical alignment
    assert report.axis_lines({"demos": "x/human-v0", "demonstrator": "noisy",
                              "alignment": "canonical"}) == [
        "- action alignment **canonical**: every action, from both sources, replaced by its "
        "force's canonical 5-vector (data.alignment)"]
    # in a variant's folder: which variant (its overrides as study.json holds them, keys
    # sorted), and where the cross-variant report is
    vdir = tmp_path / "run" / "variants" / "noisy"
    write_json(vdir / "study.json", {"config": {}, "variant": {
        "name": "noisy", "overrides": {"demonstrator": "noisy", "demo_budget": 500}}})
    assert report.axis_lines({}, vdir) == [
        f"- variant **noisy** of the study in `{tmp_path / 'run'}` (demo_budget = 500, "
        "demonstrator = 'noisy'); the cross-variant report and claims are in its report/"]
    write_json(tmp_path / "plain" / "study.json", {"config": {}})
    assert report.axis_lines({}, tmp_path / "plain") == []


def test_provenance_and_source_mismatch_lines(tmp_path):
    write_json(tmp_path / "study.json", {"config": {}})
    assert _provenance_lines(tmp_path) == [] and _source_mismatch(tmp_path) == {}
    write_json(tmp_path / "study.json", {
        "config": {}, "source_mismatch": {"demos": "self"},
        "provenance": {"package_version": "0.3.1", "source_digest": "0123456789abcdef",
                       "versions": {"jax": "0.4.38", "numpy": "2.1.0"},
                       "machine": {"cpu_model": "Some CPU", "cpu_count": 2}}})
    assert _provenance_lines(tmp_path) == [
        "- made by mixreplay 0.3.1 (source digest 0123456789ab), jax 0.4.38, numpy 2.1.0; "
        "machine: Some CPU, 2 cores"]
    assert _source_mismatch(tmp_path) == {"demos": "self"}
    write_json(tmp_path / "study.json", {"config": {}, "source_mismatch": ["demos"]})
    assert _source_mismatch(tmp_path) == {}  # not a mapping: nothing allowed


def test_report_command_refuses_a_folder_without_results(tmp_path, capsys):
    write_json(tmp_path / "study.json", {"config": {}})
    parser = argparse.ArgumentParser()
    report_cli.add_arguments(parser)
    args = parser.parse_args([str(tmp_path)])
    assert args.run_dir == [str(tmp_path)]
    assert report_cli.run(args) == 1
    err = capsys.readouterr().err
    assert err == (f"mixreplay report: error: {tmp_path}: no finished cell yet "
                   "(cells/*/result.json)\n")
    assert not (tmp_path / "report").exists()


def test_report_command_line_and_success(tmp_path, monkeypatch, capsys):
    """`mixreplay report RUN_DIR`: its usage and help text; a written report exits 0
    and prints where report.md is (write_report itself: test_report.py)."""
    parser = argparse.ArgumentParser(prog="mixreplay report")
    report_cli.add_arguments(parser)
    text = parser.format_help()
    assert text.startswith("usage: mixreplay report [-h] [--docs PAGE.md] [--title TITLE]\n"
                           "                        [--overview PAGE.md]\n"
                           "                        RUN_DIR [RUN_DIR ...]\n")
    assert "  RUN_DIR             A study's run folder (several with --overview)\n" in text
    assert "  --docs PAGE.md      Also write the report as a documentation page" in text
    md = tmp_path / "report" / "report.md"
    monkeypatch.setattr(report_cli, "write_report", lambda run_dir: md)
    assert report_cli.run(parser.parse_args([str(tmp_path)])) == 0
    assert capsys.readouterr().out == f"report: {md}\n"
