"""The report's outcomes at every checkpoint and the planner's certificates the evaluation
layouts stage keeps, on a tiny study of two ratios and two seeds: the table's counts
are those of `classify` on the replays of every checkpoint, summed over seeds; the
gallery draws the stage's certificates, and a run folder without them still reports."""

from __future__ import annotations

import csv
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from _tiny import EPISODES_STUDY, shared_run

from mixreplay.env.core import EnvParams
from mixreplay.fileio import read_json
from mixreplay.study.report import write_report
from mixreplay.study.run_folder import certificates_path, stage_path
from mixreplay.tasks.obstacle_nav import episodes as E

P = (0.0, 0.5, 1.0)  # the study's ratios
COLUMNS = ["success", "closing_in", "stuck_contact", "oscillating", "heading_away", "other"]


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> Path:
    """p in {0, 0.5, 1}, seeds 0 and 1, checkpoints at episodes 2 and 4 (shared, read only)."""
    return shared_run(tmp_path_factory, EPISODES_STUDY)


def _copy(run: Path, dest: Path, *ignore: str) -> Path:
    shutil.copytree(run, dest, ignore=shutil.ignore_patterns("datasets", "work", "mixed",
                                                             "report", *ignore))
    return dest


def _expected_counts(run: Path) -> dict[tuple[float, int], list[int]]:
    """Outcome counts per (p, checkpoint), summed over seeds, from replays made here."""
    checkpoints = [E.resolve_checkpoint(run, f"p{p:g}_s{s}", ep)
                   for p in P for s in (0, 1) for ep in (2, 4)]
    expected: dict[tuple[float, int], list[int]] = {}
    for rep in E.replay_checkpoints(run, checkpoints):
        counts = E.outcome_counts(E.classify(rep.episodes, EnvParams()))
        key = (rep.checkpoint.p, rep.checkpoint.episode)
        prev = expected.get(key, [0] * len(COLUMNS))
        expected[key] = [a + counts[c] for a, c in zip(prev, COLUMNS, strict=True)]
    return expected


def test_outcomes_at_every_checkpoint_are_classify_of_the_replays(run, tmp_path):
    copy = _copy(run, tmp_path / "run")
    text = write_report(copy).read_text()
    section = text[text.index("### Outcomes at every checkpoint"):text.index("### Gallery")
                   if "### Gallery" in text else len(text)]
    rows = [line.strip("| ").split(" | ") for line in section.splitlines()
            if line.startswith(("| 0 |", "| 0.5 |", "| 1 |"))]
    table = {(float(r[0]), int(r[1])): (int(r[2]), [int(x) for x in r[3:]]) for r in rows}
    expected = _expected_counts(run)
    assert sorted(table) == sorted(expected) == [(p, ep) for p in P for ep in (2, 4)]
    for key, counts in expected.items():
        cells, shown = table[key]
        assert cells == 2  # both seeds reached every checkpoint
        assert shown == counts, key
        assert sum(shown) == 2 * 4  # 2 seeds x 4 layouts
    # The CSV holds the same numbers; the final checkpoint's rows agree with the
    # final-checkpoint table's percentages.
    with open(copy / "report" / "episodes_per_checkpoint.csv", newline="") as f:
        got = {(float(r["p"]), int(r["checkpoint"])): [int(r[c]) for c in COLUMNS]
               for r in csv.DictReader(f)}
    assert got == expected
    final = {float(r[0]): r for r in (line.strip("| ").split(" | ")
                                      for line in text.splitlines())
             if len(r) > 8 and r[1] == "8"}
    for p in P:
        shares = [float(c.rstrip(" %")) for c in final[p][2:8]]
        assert shares == pytest.approx([100 * n / 8 for n in expected[(p, 4)]], abs=0.05)
    assert (copy / "report" / "episodes_per_checkpoint.png").stat().st_size > 1000


def test_every_finished_cell_keeps_its_replayed_episodes(run, tmp_path):
    for p in P:
        for s in (0, 1):
            cell = E.resolve_checkpoint(run, f"p{p:g}_s{s}").cell_dir
            kept = E.read_cell_episodes(cell, "deterministic", E.eval_layouts(run).seeds)
            assert kept is not None
            result = read_json(cell / "result.json")
            assert kept.checkpoints == [(e["episode"], e["checkpoint_sha256"])
                                        for e in result["evaluation"] if e["checkpoint"]]
            reps = E.replay_checkpoints(run, [E.resolve_checkpoint(run, cell.name, ep)
                                              for ep, _ in kept.checkpoints])
            for i, rep in enumerate(reps):
                assert [E.OUTCOMES[k] for k in kept.codes[i]] == rep.labels
                assert kept.success[i].tolist() == rep.episodes.success.tolist()
                assert kept.steps[i].tolist() == rep.episodes.steps.tolist()
            for field in ("positions", "actions", "success", "steps", "goal", "obstacles"):
                np.testing.assert_array_equal(getattr(kept.final, field),
                                              getattr(reps[-1].episodes, field))
            # Made again: the same bytes.
            again = tmp_path / cell.name
            shutil.copytree(cell, again, ignore=shutil.ignore_patterns(E.CELL_EPISODES_FILE))
            E.write_cell_episodes(again, kept.checkpoints, E.eval_layouts(run).seeds,
                                  E.read_study_config(run).learner_config(), "deterministic")
            assert (again / E.CELL_EPISODES_FILE).read_bytes() == \
                (cell / E.CELL_EPISODES_FILE).read_bytes()
            # Another policy or other layouts: not this file.
            assert E.read_cell_episodes(cell, "sampled", E.eval_layouts(run).seeds) is None
            assert E.read_cell_episodes(cell, "deterministic", [-1, -2, -3, -5]) is None


def test_the_report_reads_the_cells_episodes_and_replays_nothing(run, tmp_path, monkeypatch):
    replayed = _copy(run, tmp_path / "replayed", E.CELL_EPISODES_FILE)
    expected = write_report(replayed).read_text()
    assert (replayed / "report" / "episodes" / "replay.safetensors").exists()

    def refuse(*a, **k):
        raise AssertionError("replayed")

    monkeypatch.setattr(E, "replay_checkpoints", refuse)
    copy = _copy(run, tmp_path / "run")
    text = write_report(copy).read_text()
    assert text.replace(str(copy), "RUN") == expected.replace(str(replayed), "RUN")
    assert not (copy / "report" / "episodes" / "replay.safetensors").exists()
    tiles = sorted(f.name for f in (copy / "report" / "episodes").glob("*.png"))
    assert tiles == sorted(f.name for f in (replayed / "report" / "episodes").glob("*.png"))
    assert write_report(copy).read_text() == text  # again: nothing drawn differs
    # A cell file that disagrees with the saved outcomes is refused, not shown.
    from safetensors.numpy import load_file, save_file

    cell = copy / "cells" / "p1.0000_s1" / E.CELL_EPISODES_FILE
    kept = E.read_cell_episodes(cell.parent, "deterministic", E.eval_layouts(copy).seeds)
    tensors = load_file(str(cell))
    tensors["steps"] = tensors["steps"] + 1
    save_file(tensors, str(cell), metadata={"episodes": json.dumps({
        "key": E.cell_episodes_key("deterministic", E.eval_layouts(copy).seeds),
        "checkpoints": [list(c) for c in kept.checkpoints]})})
    text = write_report(copy).read_text()
    assert "The episodes could not be replayed" in text
    assert "### Outcomes at every checkpoint" not in text


def test_kept_replays_give_the_same_table_and_are_checked(run, tmp_path, monkeypatch):
    copy = _copy(run, tmp_path / "run", E.CELL_EPISODES_FILE)  # a folder of older versions
    first = write_report(copy).read_text()

    def refuse(*a, **k):
        raise AssertionError("replayed again")

    monkeypatch.setattr(E, "replay_checkpoints", refuse)
    assert write_report(copy).read_text() == first
    # A kept outcome that disagrees with the saved one is refused, not shown.
    from safetensors.numpy import load_file, save_file

    arrays = copy / "report" / "episodes" / "replay.safetensors"
    tensors = load_file(str(arrays))
    tensors["steps_all"] = tensors["steps_all"] + 1
    save_file(tensors, str(arrays))
    text = write_report(copy).read_text()
    assert "The episodes could not be replayed" in text
    assert "### Outcomes at every checkpoint" not in text


def test_the_stage_keeps_the_planners_certificates(run):
    record = read_json(certificates_path(run))
    layouts = read_json(stage_path(run, "eval_layouts"))
    assert record["seeds"] == layouts["seeds"] == [-1, -2, -3, -4]
    assert record["solved"] == layouts["physics_solved"]
    # The stage's record has the keys it always had; the certificates are a file apart.
    assert set(layouts) == {"seeds", "solvable", "length", "min_steps", "physics_solved",
                            "physics_steps", "physics_lower_bound"}
    solved, paths = E.certificates(np.asarray(layouts["seeds"]))
    assert [bool(x) for x in solved] == record["solved"]
    kept = E.stage_certificates(run)
    for s, ok, path, steps in zip(layouts["seeds"], solved, paths, layouts["physics_steps"],
                                  strict=True):
        np.testing.assert_allclose(kept[s][1], path, atol=1e-6)
        if ok:
            assert len(kept[s][1]) == steps + 1
    # Settings other than the study's: not these certificates.
    assert E.stage_certificates(run, EnvParams(max_steps=30)) is None


def test_gallery_uses_the_stage_certificates_and_plans_without_them(run, tmp_path,
                                                                    monkeypatch):
    def refuse(*a, **k):
        raise AssertionError("planned")

    copy = _copy(run, tmp_path / "run")
    monkeypatch.setattr(E, "certificates", refuse)
    text = write_report(copy).read_text()
    assert "### Gallery" in text  # at 4 episodes of training some layout is unsolved
    assert "![planner, layout" in text
    assert not (copy / "report" / "episodes" / "certificates.json").exists()
    monkeypatch.undo()
    # A run folder of an older version (no certificates file): the gallery plans them.
    old = _copy(run, tmp_path / "old", "eval_layouts_certificates.json")
    assert not certificates_path(old).exists()
    assert write_report(old).read_text().replace(str(old), "RUN") == \
        text.replace(str(copy), "RUN")
    assert (old / "report" / "episodes" / "certificates.json").exists()
