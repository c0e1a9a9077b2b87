"""The mixing axis: the config field and its tables, refusals before anything runs, the
preset variants, a tiny study across them with its report, and the axis's claims."""

import json

import numpy as np
import pytest
from _tiny import tiny_toml

from mixreplay.cli import main
from mixreplay.options import ConfigError
from mixreplay.study.config import StudyConfig, load_study_config
from mixreplay.study.report.mixing_claims import (
    claim_priority_finds_best_p,
    claim_schedule_beats_constant,
    claim_symmetric_differs,
)
from mixreplay.study.variants import AXES, build_variants, load_study

TINY = tiny_toml(ratios=(0.0, 0.5), seeds=2, episodes=4, updates_per_episode=2)


def _toml(tmp_path, text):
    f = tmp_path / "mix.toml"
    f.write_text(text)
    return f


def test_default_is_the_buffer_and_leaves_fingerprints_as_before():
    cfg = load_study_config("default")
    assert cfg.mixing == "buffer" and cfg.uses_mixed_buffer()
    assert not {"mixing", "schedule", "priority"} & set(cfg.fingerprint())
    legacy = StudyConfig(batch_mixing="exact")
    assert legacy.mixing_mode() == "batch-exact" and legacy.per_batch_mixing() == "exact"
    assert StudyConfig(mixing="batch-bernoulli").per_batch_mixing() == "bernoulli"


def test_toml_tables_for_schedule_and_priority(tmp_path):
    cfg = load_study_config("default", _toml(tmp_path, """
mixing = "schedule"
[schedule]
kind = "steps"
episodes = [0, 300, 600]
p = [0.75, 0.5, 0.25]
"""))
    assert cfg.schedule.p == (0.75, 0.5, 0.25) and cfg.per_batch_mixing() == "exact"
    assert cfg.fingerprint()["schedule"]["episodes"] == (0.0, 300.0, 600.0)
    assert StudyConfig.from_dict(cfg.to_dict()) == cfg
    cfg = load_study_config("default", _toml(tmp_path, """
mixing = "priority"
[priority]
alpha = 0.3
eps_demo = 1.0
"""))
    assert (cfg.priority.alpha, cfg.priority.beta, cfg.priority.eps_demo) == (0.3, 0.4, 1.0)
    assert not cfg.uses_mixed_buffer() and cfg.per_batch_mixing() == "none"


@pytest.mark.parametrize("preset", ["default", "mountaincar"])
def test_priority_is_accepted_with_twin_critics(tmp_path, preset):
    # the task presets' TD3 learner has twin critics already; the default preset gets them
    text = 'mixing = "priority"\n' + ("[learner]\ntwin_critics = true\n"
                                       if preset == "default" else "")
    f = _toml(tmp_path, text)
    cfg = load_study_config(preset, f)
    assert cfg.mixing == "priority" and cfg.learner.twin_critics
    cfg.validate()
    # the variants of the mixing axis are validated with the twin-critic learner too
    base, variants = load_study(preset, f, {}, "priority,buffer")
    assert base.learner.twin_critics
    assert {v.name: v.overrides for v in variants}["priority"] == {"mixing": "priority"}


@pytest.mark.parametrize(("text", "message"), [
    ('mixing = "schedule"\n[schedule]\nkind = "linear"\np0 = 1.5\np1 = 0.0\n',
     "schedule.p0: 1.5 is outside [0, 1]"),
    ('mixing = "schedule"\n[schedule]\nkind = "steps"\nepisodes = [0, 500, 200]\n'
     'p = [1.0, 0.5, 0.0]\n', "schedule.episodes: [0, 500, 200] is not strictly increasing"),
    ('mixing = "schedule"\n', "schedule: mixing = 'schedule' needs a [schedule] table"),
    ('mixing = "schedule"\n[schedule]\nkind = "cosine"\n',
     "schedule.kind: 'cosine' is not one of ['linear', 'steps']"),
    ('mixing = "priority"\n[priority]\nalpha = 1.5\n',
     "priority.alpha: 1.5 is not allowed (must be in [0, 1])"),
    ('mixing = "priority"\n[priority]\nbeta = -0.5\n',
     "priority.beta: -0.5 is not allowed (must be in [0, 1])"),
    ('mixing = "priority"\n[priority]\ngamma = 1.0\n', "priority.gamma: unknown key"),
    ('mixing = "priority"\nmode = "online"\n', "mixing: 'priority' needs mode = 'fixed'"),
    ('[priority]\nalpha = 0.5\n', "priority: only used with mixing = 'priority'"),
    ('mixing = "batch-exact"\nbatch_mixing = "bernoulli"\n',
     "batch_mixing: 'bernoulli' contradicts mixing = 'batch-exact'"),
    ('mixing = "sumtree"\n', "mixing: 'sumtree' is not one of ['buffer', 'batch-exact', "
                             "'batch-bernoulli', 'schedule', 'priority']"),
])
def test_bad_mixing_input_is_refused_naming_the_field(tmp_path, text, message):
    with pytest.raises(ConfigError) as e:
        load_study_config("default", _toml(tmp_path, text))
    assert message in str(e.value)


def test_bad_variant_tables_and_the_command_line_write_nothing(tmp_path, capsys):
    f = _toml(tmp_path, TINY + """
[[variant]]
name = "anneal"
mixing = "schedule"
schedule = {kind = "linear", p0 = 0.9, p1 = -0.1}
""")
    with pytest.raises(ConfigError, match=r"variant 'anneal': schedule.p1: -0.1 is outside"):
        load_study("default", f)
    out = tmp_path / "run"
    assert main(["study", "--config", str(f), "--out", str(out)]) == 2
    assert "schedule.p1" in capsys.readouterr().err
    assert not out.exists()


def test_the_mixing_axis_expands_to_its_variants():
    base = load_study_config("default")
    vs = build_variants(base, selection="mixing")
    assert [v.name for v in vs] == list(AXES["mixing"])
    assert [v.cfg.mixing_mode() for v in vs] == ["buffer", "batch-exact", "batch-bernoulli",
                                                 "schedule", "priority"]
    assert vs[0].same_as is None  # buffer: the study's own settings, run as a variant
    sched = vs[3].cfg.schedule
    assert (sched.kind, sched.p0, sched.p1) == ("linear", 0.75, 0.25)


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    base = tmp_path_factory.mktemp("mixing")
    toml = base / "tiny.toml"
    toml.write_text(TINY)
    out = base / "run"
    argv = ["study", "--preset", "quick", "--config", str(toml), "--out", str(out),
            "--variants", "buffer,batch-exact,schedule,priority"]
    assert main(argv) == 0
    return out


def test_every_mixing_trains_logs_its_fraction_and_is_reported(run):
    def result(variant, cell):
        return json.loads((run / "variants" / variant / "cells" / cell / "result.json")
                          .read_text())

    def fractions(variant, cell):
        import csv

        with open(run / "variants" / variant / "cells" / cell / "training.csv") as fh:
            return [float(r["demo_fraction"]) for r in csv.DictReader(fh)]

    # batch-exact at 0.5 with batch 16: exactly 8 demonstrations in every batch
    assert fractions("batch-exact", "p0.5000_s0") == [0.5] * 4
    # the schedule 0.75 -> 0.25 over 4 episodes (p = 0.75, 0.583, 0.417, 0.25):
    # round(p x 16) / 16 per episode
    assert fractions("schedule", "p0.0000_s0") == [12 / 16, 9 / 16, 7 / 16, 4 / 16]
    prio = fractions("priority", "p0.0000_s0")
    assert len(prio) == 4 and all(0 <= f <= 1 for f in prio)
    # schedule and priority do not use the cell's p: run once per seed, copied
    for variant in ("schedule", "priority"):
        copy = result(variant, "p0.5000_s0")
        assert copy["evaluation"] == result(variant, "p0.0000_s0")["evaluation"]
        assert (copy["p"], copy["cell"], copy["same_cell_as"]) == (0.5, "p0.5000_s0",
                                                                  "../p0.0000_s0")
        with open(run / "variants" / variant / "cells" / "p0.5000_s0" / "evaluation.csv") as fh:
            assert {line.split(",")[0] for line in fh.read().splitlines()[1:]} == {"0.5"}
    assert result("buffer", "p0.5000_s0")["mixed_demo_fraction"] is not None
    assert result("priority", "p0.0000_s0")["mixed_demo_fraction"] is None
    claims = json.loads((run / "report" / "claims_variants.json").read_text())["mixing_axis"]
    assert [c["claim"] for c in claims] == [
        "a schedule beats the best constant p", "priority finds the best constant p by itself",
        "symmetric sampling differs from the buffer mixture at the same p"]
    assert all(c["verdict"] != "not testable" for c in claims)
    assert "### The mixing axis's claims" in (run / "report" / "report.md").read_text()


def _view(name, mixing, curves, seeds=(0, 1, 2), fractions=None, **cfg):
    config = StudyConfig(ratios=tuple(curves), seeds=len(seeds), mixing=mixing, **cfg)
    episodes = np.array([100.0, 200.0, 300.0, 400.0])
    by_p = {p: {"seeds": list(seeds), "success_rate": np.asarray(c, float)}
            for p, c in curves.items()}
    results = [{"p": p, "seed": s, "train_demo_fraction": (fractions or {}).get(s)}
               for p in curves for s in seeds]
    return {"name": name, "config": config.to_dict(),
            "data": {"by_p": by_p, "episodes": episodes, "results": results}}


def _curves(level, jitter=(0.0, 1.0, -1.0)):
    return [[level + j] * 4 for j in jitter]


def test_mixing_claims_on_hand_made_results():
    buffer = _view("buffer", "buffer", {0.0: _curves(10), 0.5: _curves(30), 1.0: _curves(50)})
    schedule = _view("anneal", "schedule", {0.0: _curves(70)},
                     schedule={"kind": "linear", "p0": 0.9, "p1": 0.1})
    # as a mapping the schedule is a TOML table; from_dict turns it into RatioSchedule
    schedule["config"] = StudyConfig.from_dict(schedule["config"]).to_dict()
    c = claim_schedule_beats_constant([buffer, schedule])
    assert c.holds and c.numbers["anneal"]["whole"]["best_constant"] == {"variant": "buffer",
                                                                          "p": 1.0}
    slow = _view("slow", "schedule", {0.0: _curves(20)},
                 schedule={"kind": "linear", "p0": 0.9, "p1": 0.1})
    assert claim_schedule_beats_constant([buffer, slow]).verdict == "does not hold"
    # priority's realised fraction near the best constant p (1.0; margin 0.25)
    near = _view("priority", "priority", {0.0: _curves(40)},
                 fractions={0: 0.9, 1: 0.92, 2: 0.88})
    c = claim_priority_finds_best_p([buffer, near])
    assert c.holds and c.numbers["margin"] == 0.25
    far = _view("priority", "priority", {0.0: _curves(40)},
                fractions={0: 0.3, 1: 0.32, 2: 0.28})
    assert claim_priority_finds_best_p([buffer, far]).verdict == "does not hold"
    # symmetric sampling: a clear difference at 0.5, then none
    exact = _view("batch-exact", "batch-exact", {0.5: _curves(60)})
    assert claim_symmetric_differs([buffer, exact]).verdict == "holds (they differ)"
    same = _view("batch-exact", "batch-exact", {0.5: _curves(30, (1.0, -1.0, 0.0))})
    assert claim_symmetric_differs([buffer, same]).verdict.startswith("no difference found")


def test_mixing_claims_are_not_testable_without_their_variants():
    buffer = _view("buffer", "buffer", {0.0: _curves(10), 0.5: _curves(30)})
    for claim in (claim_schedule_beats_constant, claim_priority_finds_best_p,
                  claim_symmetric_differs):
        assert claim([buffer]).verdict == "not testable"
        assert claim([]).verdict == "not testable"
    # variants differing in more than the mixing are not compared
    other = _view("batch-exact", "batch-exact", {0.5: _curves(60)}, demonstrator="expert")
    assert claim_symmetric_differs([buffer, other]).verdict == "not testable"


class _Stop(Exception):
    pass


def test_an_interrupted_priority_cell_resumes_to_the_same_result(run, tmp_path):
    """Killed after its first chunk (the priorities saved with the training state), the
    cell ends with the result of an uninterrupted one."""
    import dataclasses

    from mixreplay.data.priority import PriorityConfig
    from mixreplay.study.cell import train_cell
    from mixreplay.study.run_folder import TRAIN_STATE_FILE, DatasetRef
    from mixreplay.study.runner import cell_jobs

    st = {n: json.loads((run / "stages" / f"{n}.json").read_text())
          for n in ("exploration", "eval_layouts")}
    demos_stage = next((run / "stages").glob("demos*.json"))
    d = json.loads(demos_stage.read_text())
    demos = DatasetRef(d["dataset_id"], d["data_dir"], d["digest"])
    expl = DatasetRef(st["exploration"]["dataset_id"], st["exploration"]["data_dir"],
                      st["exploration"]["digest"])
    cfg = load_study_config("quick", _toml(tmp_path, TINY))
    cfg = dataclasses.replace(cfg, mixing="priority", ratios=(0.5,), seeds=1,
                              priority=PriorityConfig(alpha=1.0, beta=1.0, eps_demo=1.0))
    whole = cell_jobs(cfg, tmp_path / "whole", demos, expl, st["eval_layouts"])[0]
    cut = cell_jobs(cfg, tmp_path / "cut", demos, expl, st["eval_layouts"])[0]
    train_cell(whole)

    def stop_after_first_chunk(msg):
        if msg.get("phase") == "train" and msg["episode"] == 2:
            raise _Stop

    with pytest.raises(_Stop):
        train_cell(cut, stop_after_first_chunk)
    assert (cut.cell_dir / TRAIN_STATE_FILE).exists()
    train_cell(cut)
    for name in ("result.json", "training.csv", "evaluation.csv"):
        assert (cut.cell_dir / name).read_text() == (whole.cell_dir / name).read_text()


def test_variants_without_p_get_one_row_and_no_ratio_claims(run):
    from mixreplay.fileio import read_csv
    from mixreplay.study.report import check_claims, collect, policy_view, summary_table
    from mixreplay.study.report.claims import NOT_APPLICABLE

    out = run / "report"
    view = {n: policy_view(collect(run / "variants" / n), "deterministic")
            for n in ("buffer", "schedule", "priority")}
    # the cross-variant table: a row per p for buffer and batch-exact, one for schedule
    # and priority (their p=0 and p=0.5 cells are copies of one run)
    rows = read_csv(out / "variants_table.csv")
    assert [(r["variant"], r["p"]) for r in rows] == [
        ("buffer", "0.0"), ("buffer", "0.5"), ("batch-exact", "0.0"), ("batch-exact", "0.5"),
        ("schedule", "any (not used)"), ("priority", "any (not used)")]
    for name, row in (("schedule", rows[4]), ("priority", rows[5])):
        table = summary_table(view[name])
        assert [r["success_rate_auc"] for r in table] == [table[0]["success_rate_auc"]] * 2
        assert float(row["success_rate_auc"]) == pytest.approx(table[0]["success_rate_auc"])
        assert int(row["seeds"]) == 2
    md = (out / "variants_table.md").read_text().split("\n")
    sched = [line for line in md if line.startswith("| schedule |")]
    assert len(sched) == 1 and sched[0].split(" | ")[1:3] == ["any (not used)", "2"]
    assert sum(line.startswith("|") for line in md) == 2 + 6  # header, separator, 6 rows
    # the paper's four claims: tested for buffer, not applicable for schedule and priority
    per_variant = json.loads((out / "claims_variants.json").read_text())["per_variant"]
    assert [c["verdict"] for c in per_variant["buffer"]] == [
        c.verdict for c in check_claims(view["buffer"])]
    assert NOT_APPLICABLE not in [c["verdict"] for c in per_variant["buffer"]]
    for name in ("schedule", "priority"):
        assert [(c["verdict"], c["holds"]) for c in per_variant[name]] == [
            (NOT_APPLICABLE, False)] * 4
        # the variant's own report says the same, and leaves the cross-variant claims to
        # the run folder's report
        own = json.loads((run / "variants" / name / "report" / "claims.json").read_text())
        assert [c["verdict"] for c in own] == [NOT_APPLICABLE] * 4 + [
            "tested across variants"] * 2
    report_md = (out / "report.md").read_text().split("\n")
    assert [line.split(" | ")[0] for line in report_md  # both policies' sections
            if line.startswith("| ") and line.count(NOT_APPLICABLE) == 4] == [
        "| schedule", "| priority"] * 2


def test_the_four_claims_are_not_applicable_where_p_is_not_used():
    curves = {0.0: _curves(40), 0.5: _curves(40), 1.0: _curves(40)}
    for mixing, applies in (("buffer", True), ("batch-exact", True), ("schedule", False),
                            ("priority", False)):
        v = _view(mixing, mixing, curves,
                  **({"schedule": {"kind": "linear", "p0": 0.9, "p1": 0.1}}
                     if mixing == "schedule" else {}))
        data = {**v["data"], "config": v["config"], "final_window": 1,
                "eval_every": 100}
        for d in data["by_p"].values():
            d["mean_steps"] = np.full_like(d["success_rate"], 12.0)
            d["steps_over_min"] = d["mean_steps"] / 10
        from mixreplay.study.report.claims import NOT_APPLICABLE, check_claims

        verdicts = [c.verdict for c in check_claims(data)]
        assert len(verdicts) == 4
        assert (NOT_APPLICABLE in verdicts) is not applies
        if applies:  # equal curves at every p: claim 1 holds (difference 0 points)
            assert check_claims(data)[0].holds
        else:
            assert verdicts == [NOT_APPLICABLE] * 4
