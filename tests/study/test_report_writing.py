"""The report's figures and whole reports, checked by what they hold: each figure's lines,
bands, colours, labels and layout read back from the matplotlib figure; report.md line
by line for small run folders on disk (one grid and with variants), with the files
beside it. Figures are recorded at `savefig` (the figure object kept, a marker written
in place of the PNG) so a report takes a fraction of a second; one test per figure
function renders a real PNG and decodes it."""

from __future__ import annotations

import json
from pathlib import Path

import matplotlib
import numpy as np
import pytest

matplotlib.use("Agg")
import matplotlib.figure  # noqa: E402
import matplotlib.image  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402

from mixreplay.fileio import read_csv, write_json  # noqa: E402
from mixreplay.study import report  # noqa: E402
from mixreplay.study.config import StudyConfig  # noqa: E402
from mixreplay.study.report import (  # noqa: E402
    METRICS,
    ClaimRecord,
    ReportError,
    bootstrap_ci,
    check_claims,
    markdown_table,
    plot_metric,
    plot_variants,
    policy_view,
    summary_table,
    variants_table,
    write_report,
)
from mixreplay.study.report.loading import study_variants  # noqa: E402
from mixreplay.study.report.tables import _claim_rows  # noqa: E402
from mixreplay.study.report.writing import _policy_section, _variant_entries  # noqa: E402
from mixreplay.study.run_folder import cell_name  # noqa: E402

EPISODES = np.array([100.0, 200.0, 300.0, 400.0])
VIRIDIS = plt.get_cmap("viridis")


class Figures:
    """Stands in for `Figure.savefig`: keeps each figure and its keywords, and writes
    'figure K' where the image would be (so the file on disk names the figure)."""

    def __init__(self):
        self.saved: list[tuple[matplotlib.figure.Figure, dict]] = []

    def record(self, fig, fname, **kw):
        Path(fname).write_text(f"figure {len(self.saved)}")
        self.saved.append((fig, kw))

    def at(self, path):
        """(figure, savefig keywords) of the image written at `path`."""
        return self.saved[int(Path(path).read_text().split()[1])]


@pytest.fixture
def figures(monkeypatch):
    rec = Figures()
    monkeypatch.setattr(matplotlib.figure.Figure, "savefig",
                        lambda fig, fname, **kw: rec.record(fig, fname, **kw))
    yield rec
    plt.close("all")


def _curves(seed, n_seeds=3, level=60.0):
    rng = np.random.default_rng(seed)
    return np.clip(level * (1 - np.exp(-np.arange(1, 5) / 2.0)) + rng.normal(0, 5, (n_seeds, 4)),
                   0, 100)


def _view(by_p, policy=None):
    """In-memory data as `policy_view` gives it: {p: success curves}, steps derived."""
    data = {"episodes": EPISODES, "by_p": {
        p: {"seeds": list(range(len(a))), "success_rate": a, "mean_steps": 30 - a / 5,
            "success_rate_solvable": np.minimum(a / 0.8, 100), "steps_over_min": 3 - a / 50}
        for p, a in by_p.items()}}
    if policy:
        data["policy"] = policy
    return data


def _stats(a):
    """Per checkpoint j: (mean, low, high) of the seeds' values, the bootstrap drawn with
    seed j (as the figures draw it)."""
    return np.array([bootstrap_ci(a[:, j], seed=j) for j in range(a.shape[1])])


def _band(ax):
    """The (low, high) curves of each fill_between band of an axes."""
    out = []
    for coll in ax.collections:
        v = coll.get_paths()[0].vertices
        n = len(EPISODES)
        # fill_between's polygon: (x0, hi0) closing point, low curve forward, high curve back
        lo = v[1:n + 1, 1]
        hi = v[n + 2:2 * n + 2, 1][::-1]
        np.testing.assert_allclose(v[1:n + 1, 0], EPISODES)
        out.append((lo, hi))
    return out


# ----------------------------------------------------------------------------- plot_metric


def test_plot_metric_lines_bands_and_labels(figures, tmp_path, monkeypatch):
    monkeypatch.setitem(matplotlib.rcParams, "image.cmap", "plasma")  # a user's matplotlibrc
    data = _view({0.0: _curves(0), 0.5: _curves(1, n_seeds=1), 1.0: _curves(2, n_seeds=4)},
                 policy="sampled")
    (tmp_path / "fig").mkdir()  # an existing folder is fine
    path = plot_metric(data, "success_rate", tmp_path / "fig" / "success.png")
    assert path == tmp_path / "fig" / "success.png"
    fig, kw = figures.at(path)
    assert kw == {"format": "png"}
    assert plt.get_fignums() == []  # closed after saving
    np.testing.assert_allclose(fig.get_size_inches(), [7, 4.2])
    assert fig.dpi == 120
    (ax,) = fig.axes
    assert ax.get_position().x0 != pytest.approx(0.125)  # tight_layout moved the axes
    assert [ln.get_label() for ln in ax.lines] == [
        "p = 0 (3 seeds)", "p = 0.5 (1 seeds)", "p = 1 (4 seeds)"]
    for i, (ln, p) in enumerate(zip(ax.lines, (0.0, 0.5, 1.0), strict=True)):
        a = data["by_p"][p]["success_rate"]
        want = _stats(a)
        np.testing.assert_array_equal(ln.get_xdata(), EPISODES)
        np.testing.assert_array_equal(ln.get_ydata(), want[:, 0])
        assert ln.get_color() == VIRIDIS(0.9 * i / 2)
        assert (ln.get_marker(), ln.get_markersize()) == ("o", 3)
    # one seed at p=0.5: no band; the others' bands are the intervals of seed j's draw
    bands = _band(ax)
    assert len(bands) == 2
    for (lo, hi), p in zip(bands, (0.0, 1.0), strict=True):
        a = data["by_p"][p]["success_rate"]
        want = _stats(a)
        np.testing.assert_allclose(lo, want[:, 1])
        np.testing.assert_allclose(hi, want[:, 2])
    for coll, i in zip(ax.collections, (0, 2), strict=True):
        np.testing.assert_allclose(coll.get_facecolor()[0], [*VIRIDIS(0.9 * i / 2)[:3], 0.2])
        np.testing.assert_array_equal(coll.get_linewidth(), [0])
    assert ax.get_xlabel() == "training episodes"
    assert ax.get_ylabel() == "Success rate (%)"
    assert ax.get_ylim() == (-2, 102)
    assert ax.xaxis.get_gridlines()[0].get_visible()
    assert ax.xaxis.get_gridlines()[0].get_alpha() == 0.3
    legend = ax.get_legend()
    assert legend.get_title().get_text() == "demonstration ratio"
    assert [t.get_text() for t in legend.get_texts()] == [ln.get_label() for ln in ax.lines]
    assert {t.get_fontsize() for t in legend.get_texts()} == {8}
    assert ax.get_title() == ("Success rate (%) (sampled policy): mean over seeds, 95% "
                              "bootstrap band")
    assert ax.title.get_fontsize() == 9


def test_plot_metric_steps_two_ratios_and_no_policy(figures, tmp_path):
    data = _view({0.0: _curves(3), 1.0: _curves(4)})
    path = plot_metric(data, "mean_steps", tmp_path / "a" / "b" / "steps")  # new folders
    fig, kw = figures.at(path)
    assert kw == {"format": "png"}  # no suffix: PNG
    (ax,) = fig.axes
    assert [ln.get_color() for ln in ax.lines] == [VIRIDIS(0.0), VIRIDIS(0.9)]
    assert ax.get_ylabel() == METRICS["mean_steps"][0]
    assert ax.get_ylim() != (-2, 102)  # steps: the axis fits the data
    lo, hi = ax.get_ylim()
    assert lo > 10 and hi < 40
    assert ax.get_title() == f"{METRICS['mean_steps'][0]}: mean over seeds, 95% bootstrap band"
    one = plot_metric(_view({0.0: _curves(5)}), "steps_over_min", tmp_path / "one.svg")
    fig, kw = figures.at(one)
    assert kw == {"format": "svg"}
    assert fig.axes[0].lines[0].get_color() == VIRIDIS(0.0)
    assert fig.axes[0].get_ylim() != (-2, 102)
    solvable = plot_metric(data, "success_rate_solvable", tmp_path / "s.png")
    assert figures.at(solvable)[0].axes[0].get_ylim() == (-2, 102)


def test_plot_metric_writes_a_real_png(tmp_path):
    data = _view({0.0: _curves(6), 1.0: _curves(7)})
    path = plot_metric(data, "success_rate", tmp_path / "success.png")
    img = matplotlib.image.imread(path)
    assert img.shape == (504, 840, 4)  # 7 x 4.2 inches at 120 dpi
    assert not list(tmp_path.glob(".*"))  # no temporary file left
    assert plt.get_fignums() == []


# --------------------------------------------------------------------------- plot_variants


def _views(n):
    # 8 seeds: enough that a band depends on its resampling draw (with 3 the percentiles
    # are the extreme means for almost any draw)
    return [{"name": f"v{k}", "data": _view({0.0: _curves(10 + k, 8), 1.0: _curves(20 + k, 8)})}
            for k in range(n)]


def test_plot_variants_panels(figures, tmp_path, monkeypatch):
    monkeypatch.setitem(matplotlib.rcParams, "image.cmap", "plasma")  # a user's matplotlibrc
    views = _views(5)
    views[1]["data"]["by_p"][0.5] = {**views[1]["data"]["by_p"][0.0], "seeds": [0],
                                     "success_rate": _curves(30, n_seeds=1)}
    views[1]["data"]["by_p"] = dict(sorted(views[1]["data"]["by_p"].items()))
    path = plot_variants(views, tmp_path / "new" / "folder" / "variants_success.png")
    assert path == tmp_path / "new" / "folder" / "variants_success.png"
    fig, kw = figures.at(path)
    assert kw == {"format": "png"}
    assert plt.get_fignums() == []
    np.testing.assert_allclose(fig.get_size_inches(), [3.2 * 4, 2.6 * 2])  # 4 columns, 2 rows
    assert fig.dpi == 110
    axes = fig.axes
    assert len(axes) == 8
    assert [ax.axison for ax in axes] == [True] * 5 + [False] * 3
    assert axes[0].get_shared_x_axes().joined(axes[0], axes[6])
    assert axes[0].get_shared_y_axes().joined(axes[0], axes[6])
    for ax, v in zip(axes, views, strict=False):
        assert ax.get_title() == v["name"] and ax.title.get_fontsize() == 9
        assert ax.get_ylim() == (-2, 102)
        assert ax.xaxis.get_gridlines()[0].get_alpha() == 0.3
        ps = list(v["data"]["by_p"])
        assert [ln.get_label() for ln in ax.lines] == [f"p = {p:g}" for p in ps]
        for i, (ln, p) in enumerate(zip(ax.lines, ps, strict=True)):
            a = v["data"]["by_p"][p]["success_rate"]
            want = _stats(a)
            np.testing.assert_array_equal(ln.get_xdata(), EPISODES)
            np.testing.assert_array_equal(ln.get_ydata(), want[:, 0])
            assert ln.get_color() == VIRIDIS(0.9 * i / max(len(ps) - 1, 1))
            assert ln.get_linewidth() == 1.2
        bands = _band(ax)
        with_band = [p for p in ps if len(v["data"]["by_p"][p]["seeds"]) > 1]
        assert len(bands) == len(with_band)  # no band for one seed
        for (lo, hi), coll, p in zip(bands, ax.collections, with_band, strict=True):
            a = v["data"]["by_p"][p]["success_rate"]
            want = _stats(a)
            np.testing.assert_allclose(lo, want[:, 1])
            np.testing.assert_allclose(hi, want[:, 2])
            i = ps.index(p)
            np.testing.assert_allclose(coll.get_facecolor()[0],
                                       [*VIRIDIS(0.9 * i / max(len(ps) - 1, 1))[:3], 0.2])
            np.testing.assert_array_equal(coll.get_linewidth(), [0])
    assert axes[0].get_legend() is not None and axes[1].get_legend() is None
    assert [t.get_text() for t in axes[0].get_legend().get_texts()] == ["p = 0", "p = 1"]
    assert {t.get_fontsize() for t in axes[0].get_legend().get_texts()} == {7}
    assert fig.get_supxlabel() == "training episodes"
    assert fig.get_supylabel() == "success rate (%)"
    assert fig._supxlabel.get_fontsize() == 9 and fig._supylabel.get_fontsize() == 9
    assert axes[4].get_position().y0 != pytest.approx(0.11)  # tight_layout moved the panels


@pytest.mark.parametrize("n, cols, rows", [(1, 1, 1), (3, 3, 1), (4, 4, 1), (8, 4, 2),
                                           (9, 4, 3)])
def test_plot_variants_grid(figures, tmp_path, n, cols, rows):
    fig, _ = figures.at(plot_variants(_views(n), tmp_path / "v.png"))
    np.testing.assert_allclose(fig.get_size_inches(), [3.2 * cols, 2.6 * rows])
    assert len(fig.axes) == cols * rows
    assert sum(ax.axison for ax in fig.axes) == n
    assert fig.axes[0].get_legend() is not None


def test_plot_variants_writes_a_real_png(tmp_path):
    img = matplotlib.image.imread(plot_variants(_views(2), tmp_path / "v.png"))
    assert img.shape == (286, 704, 4)  # 2 panels of 3.2 x 2.6 inches at 110 dpi
    assert not list(tmp_path.glob(".*"))


# ------------------------------------------------------------------- run folders on disk


def _evaluations(a, p, sampled=True, physics=True):
    """A cell's evaluation records from its success curve a (4 checkpoints)."""
    ev = []
    for j, sr in enumerate(a):
        e = {"episode": int(EPISODES[j]), "checkpoint": "x", "checkpoint_sha256": "x",
             "updates": 0}
        for suffix, shift in (("", 0.0), ("_sampled", -7.0)) if sampled else (("", 0.0),):
            s = float(max(sr + shift, 0.0))
            e.update({f"success_rate{suffix}": s,
                      f"mean_steps{suffix}": 20.0 - 5 * p - s / 20 if s > 0 else None,
                      f"success_rate_solvable{suffix}": min(s / 0.8, 100.0),
                      f"steps_over_min{suffix}": 2.0 - s / 100 if s > 0 else None})
            if physics:
                e.update({f"success_rate_physics{suffix}": min(s / 0.9, 100.0),
                          f"steps_over_best{suffix}": 1.5 - s / 200 if s > 0 else None})
        ev.append(e)
    return ev


def _run(root, curves, study_extra=None, stages=True, sampled=True, physics=True, **cfg):
    """A one-grid run folder: cells with the given success curves {p: (seeds, 4)}."""
    seeds = next(iter(curves.values())).shape[0]
    config = StudyConfig(ratios=tuple(sorted(curves)), seeds=seeds, episodes=400,
                         checkpoint_every=100, **cfg)
    write_json(root / "study.json", {"config": config.to_dict(), **(study_extra or {})})
    for p, a in curves.items():
        for k in range(a.shape[0]):
            if np.isnan(a[k]).all():
                continue  # an unfinished cell
            s = config.first_seed + k
            write_json(root / "cells" / cell_name(p, s) / "result.json",
                       {"cell": cell_name(p, s), "p": p, "seed": s, "episodes": 400,
                        "evaluation": _evaluations(a[k], p, sampled, physics)})
    if stages:
        write_json(root / "stages" / "demos.json",
                   {"dataset_id": "mixreplay/demos-path-v0", "digest": "0123456789abcdef" * 4,
                    "made_by_study": True, "quality": {"success_rate": 93.25,
                                                       "mean_steps": 11.0}})
        write_json(root / "stages" / "exploration.json",
                   {"dataset_id": "mixreplay/explore-v0", "digest": "fedcba9876543210" * 4,
                    "made_by_study": False})
        write_json(root / "stages" / "eval_layouts.json",
                   {"solvable": [True] * 7 + [False], "physics_solved": [1] * 6 + [0] * 2})
    return root


def _grid(seed=0, seeds=3):
    return {0.0: _curves(seed, seeds), 1.0: _curves(seed + 1, seeds, level=70.0)}


HOW_TO_READ = (
    "How to read the tables: mean over seeds with 95% bootstrap intervals. *Final*: mean of "
    "each seed's last 3 evaluations (the last 3 checkpoint intervals). *AUC*: the curve's "
    "mean height over training (trapezoid over evaluations / episode span). *Volatility*: "
    "mean absolute change of success between consecutive evaluations of the second half of "
    "training. No value is left out: a checkpoint with no success counts as the episode "
    "limit (25 steps) in mean steps (each of its episodes ran that long); steps / bound "
    "averages the checkpoints that have a value. *Convergence* (claim 2): episodes until "
    "the success curve, linear between evaluations, first reaches the threshold, so seeds "
    "do not tie on the 100-episode grid.")


def _section(data, policy, headline, figure_names):
    """The report.md lines `_policy_section` should write for `policy`, as a reader
    expects them, from the (separately tested) table and claims."""
    view = policy_view(data, policy)
    what = ("softmax(logits), no noise" if policy == "deterministic" else
            "the Gumbel-softmax sample, seeded per layout: openai/maddpg's acting function, "
            "so the policy the paper's figures show")
    lines = [f"## {'Headline: ' if headline else ''}{policy} policy ({what})", "",
             "### Learning curves", ""]
    for m in figure_names:
        lines += [f"![{METRICS[m][0]}]({METRICS[m][1].replace('.png', '')}"
                  f"{'_sampled' if policy == 'sampled' else ''}.png)", ""]
    cross = [ClaimRecord(title, False, "not testable", "", {},
                         f"needs variants along the {axis} axis (e.g. `mixreplay study "
                         f"--variants {axis}`); this run has one grid")
             for axis, title in (("quality", report.QUALITY_CLAIM),
                                 ("alignment", report.ALIGNMENT_CLAIM))]
    # the claims table's rows are checked cell by cell in test_report_tables.py
    return [*lines, "### Final values and area under the curve", "",
            markdown_table(summary_table(view)), "### The paper's claims", "",
            *_claim_rows(check_claims(view) + cross), ""]


ALL_METRICS = list(METRICS)


def test_report_md_line_by_line(figures, tmp_path):
    prov = {"package_version": "9.9.9", "source_digest": "abcdef0123456789ffff",
            "versions": {"jax": "0.1", "numpy": "2.0"},
            "machine": {"cpu_model": "Test CPU", "cpu_count": 2}}
    run = _run(tmp_path / "run", _grid(), study_extra={"provenance": prov})
    md = write_report(run)
    assert md == run / "report" / "report.md"
    data = report.collect(run)
    lines = md.read_text().split("\n")
    head = [
        "# Demonstration-ratio study", "",
        f"Run folder `{run}`; 6 of 6 cells finished.", "",
        "- ratios p: 0, 1; seeds: 3 (from 0); 400 episodes per cell, a checkpoint every 100, "
        "an evaluation every 100",
        "- mixed buffer: 100000 slots; mode fixed; batch mixing none; batch 1024, 1 updates "
        "per episode; gradient clip 0.5 (global); self-exploration learns from 1024 "
        "transitions",
        "- data: **shared**, one self-exploration run and one demonstration set (data seed 0) "
        "for every seed, so the intervals and tests cover learner seeds only, not data "
        "variance",
        "- demos: `mixreplay/demos-path-v0` (digest 0123456789ab, made by the study)",
        "- exploration: `mixreplay/explore-v0` (digest fedcba987654, given)",
        "- evaluation: 8 fixed layouts, both policies (headline: deterministic); 7 (88%) "
        "solvable by the hard-disk oracle, 6 (75%) solvable under the env's own physics (the "
        "planner's key sequences replay to success in `core.step`): a trained agent's success "
        "ceiling is therefore 75%, against the paper's ~60% and its 'sometimes there was no "
        "path to the goal'",
        "- made by mixreplay 9.9.9 (source digest abcdef012345), jax 0.1, numpy 2.0; machine: "
        "Test CPU, 2 cores",
        "", HOW_TO_READ, ""]
    want = [*head, *_section(data, "deterministic", True, ALL_METRICS),
            *_section(data, "sampled", False, ALL_METRICS)]
    assert lines == "\n".join(want).split("\n")
    out = run / "report"
    for suffix in ("", "_sampled"):
        view = policy_view(data, "deterministic" if not suffix else "sampled")
        rows = summary_table(view)
        assert (out / f"table{suffix}.md").read_text() == markdown_table(rows)
        csv_rows = read_csv(out / f"table{suffix}.csv")
        assert [float(r["p"]) for r in csv_rows] == [0.0, 1.0]
        assert list(csv_rows[0]) == list(rows[0])
        for got, row in zip(csv_rows, rows, strict=True):
            for k, v in row.items():
                assert float(got[k]) == pytest.approx(v), k
        claims = json.loads((out / f"claims{suffix}.json").read_text())
        assert claims[:4] == [c.to_dict() for c in check_claims(view)]
        assert [c["verdict"] for c in claims[4:]] == ["not testable"] * 2
        for m, (_, fname) in METRICS.items():  # each figure is that metric's of that policy
            fig, _ = figures.at(out / fname.replace(".png", f"{suffix}.png"))
            ax = fig.axes[0]
            assert ax.get_ylabel() == METRICS[m][0]
            a = view["by_p"][1.0][m]
            np.testing.assert_array_equal(
                ax.lines[1].get_ydata(), _stats(a)[:, 0])
            policy = "deterministic" if not suffix else "sampled"
            assert ax.get_title().startswith(f"{METRICS[m][0]} ({policy} policy)")
    assert sorted(p.name for p in out.iterdir()) == sorted(
        ["report.md"] + [f"{n}{s}.{e}" for n in ("table", "claims") for s in ("", "_sampled")
                         for e in (("md", "csv") if n == "table" else ("json",))]
        + [fname.replace(".png", f"{s}.png") for _, fname in METRICS.values()
           for s in ("", "_sampled")])


def _edit_config(run, **changes):
    """Change (or with None, remove) keys of a run folder's saved config, as an older
    mixreplay wrote it or another setting would."""
    study = json.loads((run / "study.json").read_text())
    for k, v in changes.items():
        if v is None:
            study["config"].pop(k)
        else:
            study["config"][k] = v
    write_json(run / "study.json", study)


def test_report_md_other_settings_and_older_configs(figures, tmp_path):
    curves = _grid(seed=5)
    curves[1.0][2] = np.nan  # cell (1, 2) not finished
    run = _run(tmp_path / "run", curves, stages=False, physics=False, first_seed=0,
               data_seeds="per-seed", data_seed=7, update_schedule="every_steps",
               update_every_steps=25, eval_policy="sampled", batch_size=256,
               mode="online", buffer_size=5000)
    _edit_config(run, learning_starts=None,
                 learner={**StudyConfig().to_dict()["learner"], "grad_clip": 2.0})
    study = json.loads((run / "study.json").read_text())
    study["config"]["learner"].pop("grad_clip_mode")
    study["source_mismatch"] = {"demos": "self-exploration", "exploration": "demonstrations"}
    write_json(run / "study.json", study)
    lines = write_report(run).read_text().split("\n")
    data = report.collect(run)
    no_physics = [m for m in METRICS if "physics" not in m and m != "steps_over_best"]
    head = [
        "# Demonstration-ratio study", "",
        f"Run folder `{run}`; 5 of 6 cells finished.", "",
        "- ratios p: 0, 1; seeds: 3 (from 0); 400 episodes per cell, a checkpoint every 100, "
        "an evaluation every 100",
        "- mixed buffer: 5000 slots; mode online; batch mixing none; batch 256, one update "
        "per 25 environment steps; gradient clip 2.0 (global); self-exploration learns from "
        "1024 transitions",
        "- data: **per-seed**, seed s has its own self-exploration run and demonstrations "
        "(data seed 7 + s), so the intervals and tests cover data variance too",
        "  - **warning**: this dataset's source is 'self-exploration', not what --demos "
        "should hold; used because of --allow-source-mismatch",
        "  - **warning**: this dataset's source is 'demonstrations', not what --exploration "
        "should hold; used because of --allow-source-mismatch",
        "", HOW_TO_READ, ""]
    want = [*head, *_section(data, "sampled", True, no_physics),  # the headline first
            *_section(data, "deterministic", False, no_physics)]
    assert lines == "\n".join(want).split("\n")
    assert not (run / "report" / "success_physics.png").exists()
    assert "physics" not in (run / "report" / "table.md").read_text()
    # a config with its own learning_starts and clip mode, one policy only, layouts known
    # without planner verdicts, a later first seed, shared data of another seed
    from mixreplay.agent.ddpg import LearnerConfig

    run2 = _run(tmp_path / "run2", _grid(seed=8, seeds=2), sampled=False, first_seed=4,
                learning_starts=300, data_seed=3, updates_per_episode=4, batch_mixing="exact",
                learner=LearnerConfig(grad_clip_mode="per_variable"))
    write_json(run2 / "stages" / "eval_layouts.json", {"solvable": [True, False]})
    (run2 / "stages" / "exploration.json").unlink()
    _edit_config(run2, update_schedule=None)
    lines = write_report(run2).read_text().split("\n")
    data = report.collect(run2)
    assert data["policies"] == ["deterministic"]
    assert lines[2] == f"Run folder `{run2}`; 4 of 4 cells finished."
    assert lines[4].startswith("- ratios p: 0, 1; seeds: 2 (from 4); ")
    assert lines[5] == ("- mixed buffer: 100000 slots; mode fixed; batch mixing exact; batch "
                        "1024, 4 updates per episode; gradient clip 0.5 (per_variable); "
                        "self-exploration learns from 300 transitions")
    assert lines[6].startswith("- data: **shared**, one self-exploration run and one "
                               "demonstration set (data seed 3) for every seed")
    assert lines[7] == "- demos: `mixreplay/demos-path-v0` (digest 0123456789ab, made by the study)"
    assert lines[8] == ("- evaluation: 2 fixed layouts, both policies (headline: "
                        "deterministic); 1 (50%) solvable by the hard-disk oracle (no physics "
                        "planner verdicts in this run folder)")
    assert lines[9:12] == ["", HOW_TO_READ, ""]
    assert lines[12:] == "\n".join(_section(data, "deterministic", True, ALL_METRICS)).split("\n")
    assert not (run2 / "report" / "claims_sampled.json").exists()


def test_report_with_a_demonstrations_stage_given(figures, tmp_path):
    run = _run(tmp_path / "run", _grid(seed=2, seeds=2), sampled=False)
    stage = json.loads((run / "stages" / "demos.json").read_text())
    write_json(run / "stages" / "demos.json", {**stage, "made_by_study": False})
    (run / "stages" / "eval_layouts.json").unlink()
    # as an older mixreplay wrote it: no headline policy (deterministic), no data seeds
    # (shared), no learner fields (the defaults, as StudyConfig.from_dict reads them)
    _edit_config(run, eval_policy=None, data_seeds=None, learner=None)
    lines = write_report(run).read_text().split("\n")
    assert lines[5].endswith("gradient clip 0.5 (global); self-exploration learns from 1024 "
                             "transitions")
    assert lines[6].startswith("- data: **shared**, one self-exploration run")
    assert lines[7:13] == [
        "- demos: `mixreplay/demos-path-v0` (digest 0123456789ab, given)",
        "- exploration: `mixreplay/explore-v0` (digest fedcba987654, given)",
        "", HOW_TO_READ, "", "## Headline: deterministic policy (softmax(logits), no noise)"]


def test_report_refuses_results_without_metrics_and_keeps_what_was_saved(figures, tmp_path):
    run = _run(tmp_path / "run", _grid(seed=3, seeds=2), sampled=False)
    for cell in (run / "cells").iterdir():
        r = json.loads((cell / "result.json").read_text())
        for e in r["evaluation"]:
            e.pop("success_rate")
        write_json(cell / "result.json", r)
    (run / "report").mkdir()
    (run / "report" / "report.md").write_text("an earlier report")
    with pytest.raises(ReportError) as err:
        write_report(run)
    assert str(err.value) == f"{run}: the results hold no evaluation metrics"
    assert (run / "report" / "report.md").read_text() == "an earlier report"
    assert figures.saved == []


def test_the_variants_a_study_lists(tmp_path):
    assert study_variants(tmp_path) == []  # no study.json
    write_json(tmp_path / "study.json", {"config": {}})
    assert study_variants(tmp_path) == []
    write_json(tmp_path / "study.json", {"config": {}, "variants": []})
    assert study_variants(tmp_path) == []
    listed = [{"name": "a", "overrides": {}}, "b", {"overrides": {}}, {"name": "c"}]
    write_json(tmp_path / "study.json", {"config": {}, "variants": listed})
    assert study_variants(tmp_path) == [listed[0], listed[3]]
    write_json(tmp_path / "study.json", [1, 2])
    assert study_variants(tmp_path) == []
    (tmp_path / "study.json").write_text("{not json")
    with pytest.raises(ReportError) as err:
        study_variants(tmp_path)
    assert str(err.value).startswith(f"{tmp_path / 'study.json'}: study config: not valid JSON")


def test_policy_section_figures_only_for_metrics_with_values(figures, tmp_path):
    # p=0's cells have no physics metrics, p=1's do: the physics figures are made (from
    # p=1's values); a metric no cell has is left out (steps_over_best here)
    run = _run(tmp_path / "run", {0.0: _curves(40, 2)}, physics=False, sampled=False)
    p1 = _run(tmp_path / "p1", {1.0: _curves(41, 2)}, sampled=False)
    for cell in (p1 / "cells").iterdir():
        r = json.loads((cell / "result.json").read_text())
        for e in r["evaluation"]:
            e.pop("steps_over_best")
        write_json(run / "cells" / cell.name / "result.json", r)
    _edit_config(run, ratios=[0.0, 1.0])
    data = report.collect(run)
    out = run / "report"
    lines, claims = _policy_section(data, "deterministic", out, False)
    made = [m for m in METRICS if m != "steps_over_best"]
    assert lines == _section(data, "deterministic", False, made)
    assert [c.claim for c in claims] == [c.claim for c in check_claims(policy_view(
        data, "deterministic"))] + [report.QUALITY_CLAIM, report.ALIGNMENT_CLAIM]
    assert not (out / "steps_over_best.png").exists()
    fig, _ = figures.at(out / "success_physics.png")
    (ax,) = fig.axes
    assert np.isnan(ax.lines[0].get_ydata()).all() and np.isfinite(ax.lines[1].get_ydata()).all()
    assert json.loads((out / "claims.json").read_text()) == [c.to_dict() for c in claims]


# ------------------------------------------------------------------ a study with variants


def _variant_run(root, variants, **cfg):
    """A run folder with variants {name: {overrides, curves, quality, same_as, sampled}};
    a variant without curves has no folder, one with empty curves no finished cell."""
    base = StudyConfig(ratios=(0.0, 1.0), seeds=2, episodes=400, checkpoint_every=100, **cfg)
    listed = []
    for name, v in variants.items():
        rec = {"name": name, "overrides": v.get("overrides", {}), "axes": [],
               "same_as": v.get("same_as")}
        listed.append(rec)
        if "curves" not in v:
            continue
        vdir = root / "variants" / name
        _run(vdir, v["curves"] or {0.0: np.full((2, 4), np.nan)}, study_extra={"variant": rec},
             sampled=v.get("sampled", True), **cfg, **rec["overrides"])
        if v.get("quality") is None:
            (vdir / "stages" / "demos.json").unlink()
        else:
            stage = json.loads((vdir / "stages" / "demos.json").read_text())
            write_json(vdir / "stages" / "demos.json",
                       {**stage, "quality": {"success_rate": v["quality"], "mean_steps": 9.0}})
    write_json(root / "study.json", {"config": base.to_dict(), "variants": listed})
    return root


def test_variant_entries(tmp_path):
    run = _variant_run(tmp_path / "run", {
        "expert": {"overrides": {"demonstrator": "expert"}, "curves": _grid(50, 2),
                   "quality": 99.0},
        "twin": {"same_as": "expert", "curves": {}, "quality": 98.5},
        "later": {"overrides": {"demonstrator": "noisy"}},
        "empty": {"curves": {}, "quality": None},
    })
    entries, notes = _variant_entries(run)
    assert notes == ["variant later: no folder (not run yet)",
                     f"variant empty: {run / 'variants' / 'empty'}: no finished cell yet "
                     "(cells/*/result.json)"]
    assert [e["name"] for e in entries] == ["expert", "twin"]
    expert, twin = entries
    assert set(expert) == {"name", "dir", "source", "config", "overrides", "same_as",
                           "quality", "data"}
    assert expert["dir"] == expert["source"] == run / "variants" / "expert"
    assert (expert["overrides"], expert["same_as"]) == ({"demonstrator": "expert"}, None)
    assert expert["quality"] == {"success_rate": 99.0, "mean_steps": 9.0}
    assert expert["config"]["demonstrator"] == "expert"
    assert len(expert["data"]["results"]) == 4
    # a same_as variant: its own folder, config and demonstrations' quality, its twin's cells
    assert twin["dir"] == run / "variants" / "twin" and twin["source"] == expert["dir"]
    assert (twin["overrides"], twin["same_as"]) == ({}, "expert")
    assert twin["quality"] == {"success_rate": 98.5, "mean_steps": 9.0}
    assert twin["config"]["demonstrator"] == "path"
    assert twin["data"]["results"] == expert["data"]["results"]
    np.testing.assert_array_equal(twin["data"]["by_p"][1.0]["success_rate"],
                                  expert["data"]["by_p"][1.0]["success_rate"])
    # no demonstrations stage: no quality; a listed variant without overrides
    (run / "variants" / "expert" / "stages" / "demos.json").unlink()
    study = json.loads((run / "study.json").read_text())
    study["variants"][0].pop("overrides")
    write_json(run / "study.json", study)
    entries, _ = _variant_entries(run)
    assert entries[0]["quality"] is None and entries[0]["overrides"] == {}
    # a same_as variant's own study.json is read too: a broken one is named
    (run / "variants" / "twin" / "study.json").write_text("{broken")
    with pytest.raises(ReportError) as err:
        _variant_entries(run)
    assert str(err.value).startswith(
        f"{run / 'variants' / 'twin' / 'study.json'}: study config: not valid JSON (")


def test_variants_report_line_by_line(figures, tmp_path):
    run = _variant_run(tmp_path / "run", {
        "expert": {"overrides": {"demonstrator": "expert"}, "curves": _grid(60), "quality": 99.0},
        "noisy": {"overrides": {"demonstrator": "noisy", "demo_budget": 2000},
                  "curves": _grid(62), "quality": 61.5},
        "twin": {"same_as": "expert", "curves": {}, "quality": 99.0},
        "later": {"overrides": {"demonstrator": "human-like"}},
    })
    md = write_report(run)
    assert md == run / "report" / "report.md"
    for name, over in (("expert", "demonstrator = 'expert'"),
                       ("noisy", "demo_budget = 2000, demonstrator = 'noisy'")):
        own = (run / "variants" / name / "report" / "report.md").read_text().split("\n")
        assert own[:3] == ["# Demonstration-ratio study", "",  # each variant's own report
                           f"Run folder `{run / 'variants' / name}`; 6 of 6 cells finished."]
        assert (f"- variant **{name}** of the study in `{run}` ({over}); the cross-variant "
                "report and claims are in its report/") in own
    assert not (run / "variants" / "twin" / "report").exists()
    entries, _ = _variant_entries(run)
    data = {e["name"]: e["data"] for e in entries}
    want = [
        "# Study with variants", "",
        f"Run folder `{run}`: the (p, seed) grid (ratios 0, 1; 2 seeds) once per variant, in "
        "`variants/NAME/` (each with its own report: learning curves, table, the paper's four "
        "claims). Shared by every variant: the self-exploration dataset, the evaluation "
        "layouts and their planner verdicts; demonstrations and mixed buffers by the variants "
        "that draw the same ones.", "",
        "| variant | overrides | demonstrations (success of their episodes) | cells | report |",
        "|---|---|---|---|---|",
        "| expert | demonstrator = 'expert' | 99.0% | 6 | "
        "[variants/expert/report/report.md](../variants/expert/report/report.md) |",
        "| noisy | demo_budget = 2000, demonstrator = 'noisy' | 61.5% | 6 | "  # JSON's order
        "[variants/noisy/report/report.md](../variants/noisy/report/report.md) |",
        "| twin | none (same settings as expert: its cells) | 99.0% | 6 | "
        "[variants/expert/report/report.md](../variants/expert/report/report.md) |",
        "",
        "Demonstration budgets: a variant with demo_budget B draws its demonstrations from the "
        "first B transitions of the dataset only, reused after a full pass (noisy: B = 2000, "
        "at p=1 each used about 50 times).",
        "- variant later: no folder (not run yet)", ""]
    for policy, suffix in (("deterministic", ""), ("sampled", "_sampled")):
        views = [{"name": n, "data": policy_view(data[n], policy)} for n in ("expert", "noisy")]
        tables = {v["name"]: summary_table(v["data"]) for v in views}
        cross = [claim(views) for claim in report.VARIANT_CLAIMS]
        mixing = [claim(views) for claim in report.MIXING_CLAIMS]
        per_variant = {v["name"]: check_claims(v["data"]) for v in views}
        want += [f"## {'Headline: ' if not suffix else ''}{policy} policy", "",
                 f"![success per variant](variants_success{suffix}.png)", "",
                 "### Every variant x p", "", variants_table(tables),
                 f"Learning curves per variant: [expert](../variants/expert/report/success"
                 f"{suffix}.png), [noisy](../variants/noisy/report/success{suffix}.png)", "",
                 "### The two claims across variants", "", *_claim_rows(cross), "",
                 "### The mixing axis's claims", "", *_claim_rows(mixing), "",
                 "### The paper's four claims in each variant", "",
                 "| variant | " + " | ".join(c.claim for c in per_variant["expert"]) + " |",
                 "|---|---|---|---|---|"]
        for n, cs in per_variant.items():
            want.append(f"| {n} | " + " | ".join("**holds**" if c.holds else c.verdict
                                                 for c in cs) + " |")
        want.append("")
        out = run / "report"
        assert (out / f"variants_table{suffix}.md").read_text() == variants_table(tables)
        rows = read_csv(out / f"variants_table{suffix}.csv")
        assert [(r["variant"], float(r["p"])) for r in rows] == [
            ("expert", 0.0), ("expert", 1.0), ("noisy", 0.0), ("noisy", 1.0)]
        assert list(rows[0]) == ["variant", *tables["expert"][0]]
        assert float(rows[3]["success_rate_auc"]) == pytest.approx(
            tables["noisy"][1]["success_rate_auc"])
        claims = json.loads((out / f"claims_variants{suffix}.json").read_text())
        assert claims == {"cross_variant": [c.to_dict() for c in cross],
                          "mixing_axis": [c.to_dict() for c in mixing],
                          "per_variant": {n: [c.to_dict() for c in cs]
                                          for n, cs in per_variant.items()}}
        fig, _ = figures.at(out / f"variants_success{suffix}.png")
        assert [ax.get_title() for ax in fig.axes] == ["expert", "noisy"]
        a = views[1]["data"]["by_p"][1.0]["success_rate"]
        np.testing.assert_array_equal(fig.axes[1].lines[1].get_ydata(),
                                      _stats(a)[:, 0])
    assert md.read_text().split("\n") == "\n".join(want).split("\n")


def test_variants_report_headline_policy_and_missing_parts(figures, tmp_path):
    # the headline policy (sampled) is not in every variant's results: the report has the
    # deterministic section only, not as headline; no budgets, no quality recorded
    run = _variant_run(tmp_path / "run", {
        "a": {"curves": _grid(70, 2), "quality": None},
        "b": {"overrides": {"alignment": "canonical"}, "curves": _grid(72, 2),
              "quality": 80.0, "sampled": False},
    }, eval_policy="sampled")
    lines = write_report(run).read_text().split("\n")
    assert lines[6:9] == [
        "| a | none | n/a | 4 | [variants/a/report/report.md](../variants/a/report/report.md) |",
        "| b | alignment = 'canonical' | 80.0% | 4 | "
        "[variants/b/report/report.md](../variants/b/report/report.md) |", ""]
    assert lines[9] == "## deterministic policy"
    assert not [x for x in lines if x.startswith("## ") and x != "## deterministic policy"]
    assert not [x for x in lines if "Demonstration budgets" in x]
    assert not (run / "report" / "claims_variants_sampled.json").exists()
    # with both policies in every variant, the headline comes first
    run2 = _variant_run(tmp_path / "run2", {
        "a": {"overrides": {"demo_budget": 1000}, "curves": _grid(74, 2), "quality": 90.0},
        "b": {"overrides": {"demonstrator": "noisy", "demo_budget": 4000},
              "curves": _grid(76, 2), "quality": 50.0},
    }, eval_policy="sampled")
    lines = write_report(run2).read_text().split("\n")
    assert [x for x in lines if x.startswith("## ")] == [
        "## Headline: sampled policy", "## deterministic policy"]
    assert lines[8:10] == [
        "", "Demonstration budgets: a variant with demo_budget B draws its demonstrations from "
        "the first B transitions of the dataset only, reused after a full pass (a: B = 1000, "
        "at p=1 each used about 100 times; b: B = 4000, at p=1 each used about 25 times)."]
    # a config of an older mixreplay (no eval_policy): the deterministic policy's is the
    # headline; the report is written again over the earlier one
    _edit_config(run2, eval_policy=None)
    heads = [x for x in write_report(run2).read_text().split("\n") if x.startswith("## ")]
    assert heads == ["## Headline: deterministic policy", "## sampled policy"]


def test_variants_report_without_results_says_why(figures, tmp_path):
    run = _variant_run(tmp_path / "run", {"a": {"curves": {}, "quality": 90.0},
                                          "b": {"overrides": {"demonstrator": "noisy"}}})
    with pytest.raises(ReportError) as err:
        write_report(run)
    assert str(err.value) == (
        f"{run}: no variant has a finished cell yet (variant a: {run / 'variants' / 'a'}: no "
        "finished cell yet (cells/*/result.json); variant b: no folder (not run yet))")
    assert not (run / "report").exists()
