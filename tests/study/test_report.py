"""The report from saved results: files, figures, table, and claim verdicts that follow the data."""

import json

import numpy as np
import pytest

from mixreplay.fileio import write_json
from mixreplay.study.config import StudyConfig
from mixreplay.study.report import ReportError, bootstrap_ci, write_report
from mixreplay.study.run_folder import cell_name


def _fake_run(tmp_path, curves):
    """A run folder whose cells have the given success curves {p: (seeds, ckpts)}."""
    ps = sorted(curves)
    seeds = next(iter(curves.values())).shape[0]
    n_ckpt = next(iter(curves.values())).shape[1]
    cfg = StudyConfig(ratios=tuple(ps), seeds=seeds, episodes=100 * n_ckpt, checkpoint_every=100)
    write_json(tmp_path / "study.json", {"config": cfg.to_dict()})
    rng = np.random.default_rng(0)
    for p in ps:
        for s in range(seeds):
            ev = []
            for j, sr in enumerate(curves[p][s]):
                steps = 20.0 - 8 * p + 6 * (p == 0.5) + rng.normal(0, 0.3)
                ev.append({"episode": 100 * (j + 1), "checkpoint": "x", "checkpoint_sha256": "x",
                           "updates": 0, "success_rate": float(sr),
                           "mean_steps": steps if sr > 0 else None,
                           "success_rate_solvable": min(100.0, sr / 0.7),
                           "steps_over_min": steps / 10 if sr > 0 else None,
                           "successes": int(sr), "solvable_layouts": 70})
            write_json(tmp_path / "cells" / cell_name(p, s) / "result.json",
                       {"cell": cell_name(p, s), "p": p, "seed": s, "evaluation": ev,
                        "episodes": cfg.episodes})
    return tmp_path


def _claims(run):
    return {c["claim"]: c for c in json.loads((run / "report" / "claims.json").read_text())}


def test_report_files_and_paper_like_data(tmp_path):
    rng = np.random.default_rng(1)
    t = np.arange(1, 11)
    fast = 60 * (1 - np.exp(-t / 1.0))
    slow = 60 * (1 - np.exp(-t / 4.0))
    curves = {
        0.0: slow + rng.normal(0, 1, (5, 10)),
        0.5: 30 + rng.normal(0, 12, (5, 10)),  # volatile and worst
        1.0: fast + rng.normal(0, 1, (5, 10)),
    }
    run = _fake_run(tmp_path, curves)
    md = write_report(run)
    out = run / "report"
    for name in ("report.md", "table.csv", "table.md", "claims.json", "success.png",
                 "steps.png", "success_solvable.png", "steps_over_min.png"):
        assert (out / name).stat().st_size > 0, name
    import matplotlib.image

    img = matplotlib.image.imread(out / "success.png")
    assert img.ndim == 3 and img.shape[0] > 200
    text = md.read_text()
    assert "![Success rate (%)](success.png)" in text and "| 0.5 |" in text
    claims = _claims(run)
    assert claims["p=1 converges faster"]["holds"]
    assert claims["p=1 takes fewer steps"]["holds"]
    assert claims["p=0.5 is the most volatile and the worst"]["holds"]
    # final success ~58 (p=0, slow) vs ~60 (p=1): shown equivalent within 10 points
    c1 = claims["p=0 and p=1 reach similar success"]
    assert abs(c1["numbers"]["difference"]) < 10 and c1["holds"], c1


def test_claims_fail_when_the_data_disagree(tmp_path):
    rng = np.random.default_rng(2)
    same = np.linspace(0, 50, 10)
    curves = {0.0: same + rng.normal(0, 1, (4, 10)), 1.0: 0.5 * same + rng.normal(0, 1, (4, 10))}
    run = _fake_run(tmp_path, curves)
    write_report(run)
    claims = _claims(run)
    assert not claims["p=0 and p=1 reach similar success"]["holds"]  # 25 points apart
    assert not claims["p=1 converges faster"]["holds"]
    assert claims["p=0.5 is the most volatile and the worst"]["verdict"] == "not testable"
    # a claim the run cannot test reads "not testable" in report.md, never a verdict
    rows = {line.split(" | ")[0][2:]: line.split(" | ")[1]
            for line in (run / "report" / "report.md").read_text().split("\n")
            if line.startswith("| ") and " | " in line}
    for claim in ("p=0.5 is the most volatile and the worst",
                  "demonstration quality drives the speed-up of p=1",
                  "action mismatch explains the mixed-ratio dip"):
        assert rows[claim] == "not testable", rows[claim]
    assert rows["p=0 and p=1 reach similar success"] == "**does not hold**"


def test_bootstrap_interval_and_errors(tmp_path):
    m, lo, hi = bootstrap_ci(np.array([1.0, 2.0, 3.0, 4.0, 100.0]))
    assert lo < m < hi and m == pytest.approx(22.0)
    assert bootstrap_ci(np.array([5.0, 5.0])) == (5.0, 5.0, 5.0)
    with pytest.raises(ReportError, match="not a study run folder"):
        write_report(tmp_path)


def test_report_says_when_a_dataset_of_another_source_was_allowed(tmp_path):
    t = np.arange(1, 5, dtype=float)
    run = _fake_run(tmp_path, {0.0: np.tile(10 * t, (2, 1)), 1.0: np.tile(20 * t, (2, 1))})
    md = write_report(run).read_text()
    assert "allow-source-mismatch" not in md
    study = json.loads((run / "study.json").read_text())
    write_json(run / "study.json", {**study, "source_mismatch": {"demos": "self-exploration"}})
    md = write_report(run).read_text()
    assert "this dataset's source is 'self-exploration'" in md
    assert "--allow-source-mismatch" in md
    # Figures are written under unique temporary names: no fixed .tmp.png left behind.
    assert not list((run / "report").glob(".*"))


def test_convergence_is_interpolated_between_evaluations():
    from mixreplay.study.report import interpolated_episodes_to_threshold

    episodes = np.array([100.0, 200.0, 300.0])
    curves = np.array([[10.0, 30.0, 60.0], [50.0, 60.0, 70.0], [0.0, 10.0, 20.0]])
    got = interpolated_episodes_to_threshold(curves, episodes, 40.0, never=400.0)
    # 200 + (40-30)/(60-30)*100; from (0, 0) to (100, 50); never reached
    np.testing.assert_allclose(got, [200 + 100 / 3, 80.0, 400.0])


def test_steps_of_a_checkpoint_without_success_count_as_the_episode_limit(tmp_path):
    rng = np.random.default_rng(3)
    curves = {p: np.clip(np.linspace(0, 60, 6) + rng.normal(0, 2, (3, 6)), 0, 100)
              for p in (0.0, 1.0)}
    for c in curves.values():
        c[:, 0] = 0.0  # the first checkpoint solves nothing: no mean steps in the results
    run = _fake_run(tmp_path, curves)
    write_report(run)
    table = (run / "report" / "table.md").read_text()
    assert "n/a" not in table
    import csv

    with (run / "report" / "table.csv").open() as f:
        rows = list(csv.DictReader(f))
    for row in rows:
        assert np.isfinite(float(row["mean_steps_auc"]))
    text = (run / "report" / "report.md").read_text()
    assert "counts as the episode limit (25 steps)" in text
    # the results hold no sampled metrics: the report says nothing about that policy
    assert "sampled policy" not in text and not (run / "report" / "claims_sampled.json").exists()
