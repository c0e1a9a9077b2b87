"""Evaluation episodes replayed, classified and drawn: the failure rules on hand-made
episodes, the gallery's choice of layouts, and on a tiny study run folder the
`mixreplay episodes` command (outcomes equal the saved ones, pictures written, bad
input refused in one line) and the report's section."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from _tiny import EPISODES_STUDY, shared_run

from mixreplay.cli import main
from mixreplay.env.core import EnvParams
from mixreplay.fileio import read_json, write_json
from mixreplay.study.run_folder import StudyError, cell_path, chunk_path
from mixreplay.tasks.obstacle_nav import episodes as E
from mixreplay.tasks.obstacle_nav.episodes_report import gallery_layouts

PARAMS = EnvParams()
T = PARAMS.max_steps
FAR = np.array([[5.0, 5.0]])  # an obstacle nowhere near


def _episode(path, goal, obstacles=FAR, success=False):
    """One hand-made episode: positions (T + 1, 2) (a shorter path holds its last point)."""
    path = np.asarray(path, float)
    if len(path) < T + 1:
        path = np.concatenate([path, np.repeat(path[-1:], T + 1 - len(path), 0)])
    steps = T if not success else len(path) - 1
    return E.Episodes(np.array([-1]), path[None], np.zeros((1, T, 5)), np.array([success]),
                      np.array([steps]), np.asarray(goal, float)[None],
                      np.asarray(obstacles, float)[None])


def _line(start, velocity, n=T + 1):
    return np.asarray(start, float) + np.arange(n)[:, None] * np.asarray(velocity, float)


def _label(ep, rules=None):
    (label,) = E.classify(ep, PARAMS, rules)
    return label


# ------------------------------------------------------------------- the failure rules


def test_an_episode_that_reached_the_goal_is_a_success():
    assert _label(_episode(_line([-1, 0], [0.1, 0], 11), [0, 0], success=True)) == "success"


def test_timed_out_while_still_closing_in():
    # 0.05 per step towards a goal 2 away: 0.75 short after 25 steps, still closing.
    ep = _episode(_line([-1, 0], [0.05, 0]), [1, 0])
    assert _label(ep) == "closing_in"
    # The same approach that stopped on the last step is no longer "still closing".
    path = _line([-1, 0], [0.05, 0])
    path[-1] = path[-2]
    assert _label(_episode(path, [1, 0])) != "closing_in"


def test_stuck_in_contact_with_an_obstacle():
    # Pressed against an obstacle between the agent and the goal, not moving.
    obstacle = [[0.25, 0.0]]  # centre distance 0.25 = agent + obstacle radius: touching
    ep = _episode(np.zeros((T + 1, 2)), [1, 0], obstacle)
    assert _label(ep) == "stuck_contact"
    # Sunk slightly into it (the soft contact) counts too; 0.05 away does not.
    assert _label(_episode(np.full((T + 1, 2), 0.01) * [1, 0], [1, 0], obstacle)) == \
        "stuck_contact"
    assert _label(_episode(np.full((T + 1, 2), -0.05) * [1, 0], [1, 0], obstacle)) == "other"


def test_contact_in_under_half_the_window_is_not_stuck():
    obstacle = [[0.25, 0.0]]
    path = np.zeros((T + 1, 2))
    path[-5:] = [-0.05, 0.0]  # the last 5 of 8 window steps clear of the obstacle
    assert _label(_episode(path, [1, 0], obstacle)) == "other"
    path = np.zeros((T + 1, 2))
    path[-4:] = [-0.05, 0.0]  # 4 of 8 in contact: half the window
    assert _label(_episode(path, [1, 0], obstacle)) == "stuck_contact"


def test_sliding_along_an_obstacle_towards_the_goal_is_closing_in():
    # In contact throughout, but the distance still falls by 0.05 a step.
    path = _line([-1, 0], [0.05, 0])
    obstacles = path + [0, 0.25]  # one touching from above at every step
    assert _label(_episode(path, [1, 0], obstacles)) == "closing_in"


def test_oscillating_near_the_goal():
    # Back and forth through the goal, 0.15 either side: never within 0.1 of it.
    path = np.zeros((T + 1, 2))
    path[:, 0] = np.where(np.arange(T + 1) % 2 == 0, 0.15, -0.15)
    assert _label(_episode(path, [0, 0])) == "oscillating"
    # Hovering 0.2 from it is "near" too; 0.35 is not.
    assert _label(_episode(np.full((T + 1, 2), [0.2, 0.0]), [0, 0])) == "oscillating"
    assert _label(_episode(np.full((T + 1, 2), [0.35, 0.0]), [0, 0])) == "other"


def test_heading_away_from_the_goal():
    ep = _episode(_line([0, 0], [-0.05, 0]), [0.5, 0])
    assert _label(ep) == "heading_away"


def test_rules_have_thresholds_one_can_change():
    ep = _episode(_line([-1, 0], [0.01, 0]), [1, 0])  # closing in, by 0.08 over 8 steps
    assert _label(ep) == "other"
    assert _label(ep, E.FailureRules(min_progress=0.05)) == "closing_in"
    assert _label(ep, E.FailureRules(window=12)) == "closing_in"  # 0.12 over 12 steps
    with pytest.raises(ValueError, match="window"):
        E.classify(ep, PARAMS, E.FailureRules(window=0))
    with pytest.raises(ValueError, match="contact_fraction"):
        E.classify(ep, PARAMS, E.FailureRules(contact_fraction=0.0))


def test_many_episodes_at_once_and_counts():
    eps = [_episode(_line([-1, 0], [0.05, 0]), [1, 0]),
           _episode(np.zeros((T + 1, 2)), [1, 0], [[0.25, 0.0]]),
           _episode(_line([0, 0], [-0.05, 0]), [0.5, 0])]
    both = E.Episodes(*(np.concatenate([getattr(e, f) for e in eps])
                        for f in E.Episodes.__dataclass_fields__))
    labels = E.classify(both, PARAMS)
    assert labels == ["closing_in", "stuck_contact", "heading_away"]
    counts = E.outcome_counts(labels)
    assert counts == {"success": 0, "closing_in": 1, "stuck_contact": 1, "oscillating": 0,
                      "heading_away": 1, "other": 0}
    assert list(counts) == list(E.OUTCOMES)


def test_straight_segment_blocked():
    start = np.array([[-1.0, 0.0], [-1.0, 1.0]])
    goal = np.array([[1.0, 0.0], [1.0, 1.0]])
    obstacles = np.array([[[0.0, 0.2]], [[0.0, 0.2]]])  # 0.2 from the first segment only
    assert E.straight_segment_blocked(start, goal, obstacles, PARAMS).tolist() == [True, False]


# ------------------------------------------------------------------- the gallery's layouts


def test_gallery_takes_the_most_different_layouts_then_the_worst():
    # 4 cells (p 0, 0, 1, 1) x 6 layouts.
    success = np.array([[1, 1, 0, 0, 0, 1],
                        [1, 0, 0, 0, 1, 1],
                        [0, 1, 1, 0, 1, 1],
                        [0, 1, 1, 0, 0, 1]], bool)
    p = [0.0, 0.0, 1.0, 1.0]
    # spreads: layout 0: 1, 2: 1, 1: 0.5, 4: 0; the least solved others: 3 (never), 4.
    assert gallery_layouts(success, p, different=2, worst=2) == [0, 2, 3, 4]
    assert gallery_layouts(success, p, different=3, worst=1) == [0, 2, 1, 3]
    # A layout every cell solves is never among the worst.
    assert gallery_layouts(success, p, different=0, worst=6) == [3, 0, 2, 4, 1]
    assert gallery_layouts(np.ones((4, 3), bool), p) == []


# ------------------------------------------------------------------- a tiny run folder

@pytest.fixture(scope="module")
def run(tmp_path_factory) -> Path:
    """p in {0, 0.5, 1}, seeds 0 and 1, checkpoints at episodes 2 and 4 (shared, read only)."""
    return shared_run(tmp_path_factory, EPISODES_STUDY)


def test_replay_gives_the_saved_outcomes_of_every_checkpoint_and_policy(run):
    checkpoints = [E.resolve_checkpoint(run, cell, ep) for cell in ("p0_s0", "p1_s0")
                   for ep in (2, 4)]
    for policy in ("deterministic", "sampled"):
        reps = E.replay_checkpoints(run, checkpoints, policy)
        for rep in reps:
            saved = read_json(chunk_path(rep.checkpoint.cell_dir, rep.checkpoint.episode))
            key = "eval_layouts" + ("" if policy == "deterministic" else "_sampled")
            assert rep.episodes.success.tolist() == saved[key]["success"]
            assert rep.episodes.steps.tolist() == saved[key]["steps"]
            assert len(rep.labels) == 4 and set(rep.labels) <= set(E.OUTCOMES)
            # The path starts at the layout's start and moves.
            assert rep.episodes.positions.shape == (4, T + 1, 2)


def test_a_replay_that_differs_from_the_saved_outcome_is_refused(run):
    ckpt = E.resolve_checkpoint(run, "p0_s0", 4)
    (rep,) = E.replay_checkpoints(run, [ckpt])
    saved = E.saved_outcomes(ckpt, "deterministic")
    E.check_outcomes(rep.episodes, saved, "here")
    wrong = {"success": saved["success"], "steps": [s + 1 for s in saved["steps"]]}
    with pytest.raises(StudyError, match=r"here: the replay of layout -1 gives success=.*4 "
                                         r"layouts differ"):
        E.check_outcomes(rep.episodes, wrong, "here")


def test_a_longer_episode_limit_replays_without_the_check(run):
    ckpt = E.resolve_checkpoint(run, "p1_s0")
    (short,) = E.replay_checkpoints(run, [ckpt])
    (long,) = E.replay_checkpoints(run, [ckpt], max_steps=2 * T)
    assert long.episodes.positions.shape == (4, 2 * T + 1, 2)
    # The deterministic policy's first 25 steps are the same episode.
    np.testing.assert_array_equal(long.episodes.positions[:, : T + 1],
                                  short.episodes.positions)
    assert (long.episodes.success >= short.episodes.success).all()


def test_episodes_command_draws_every_layout(run, tmp_path, capsys):
    out = tmp_path / "pictures"
    assert main(["episodes", str(run), "--cell", "p0_s0", "--checkpoint", "4",
                 "--out", str(out)]) == 0
    record = json.loads((out / "episodes.json").read_text())
    saved = read_json(chunk_path(cell_path(run, 0.0, 0), 4))["eval_layouts"]
    assert [e["success"] for e in record["episodes"]] == saved["success"]
    assert [e["steps"] for e in record["episodes"]] == saved["steps"]
    assert [e["layout_seed"] for e in record["episodes"]] == [-1, -2, -3, -4]
    assert record["checked_against_saved"] and record["cell"] == "p0.0000_s0"
    assert sum(record["outcomes"].values()) == 4
    from PIL import Image

    for e in record["episodes"]:
        png = Image.open(out / f"layout{e['layout_seed']}.png")
        assert png.format == "PNG" and png.size[0] > png.size[1] > 100
        gif = Image.open(out / f"layout{e['layout_seed']}.gif")
        assert gif.format == "GIF" and gif.n_frames >= e["steps"] + 1
    printed = capsys.readouterr()
    assert printed.out.count(".png") == 4 and printed.out.count(".gif") == 4
    assert "p0.0000_s0 checkpoint 4 (deterministic)" in printed.err


def test_episodes_command_picks_layouts_policy_and_limit(run, tmp_path):
    out = tmp_path / "some"
    assert main(["episodes", str(run), "--cell", "p1.0000_s0", "--layouts", "-3", "-1",
                 "--policy", "sampled", "--max-steps", "30", "--no-gif",
                 "--out", str(out)]) == 0
    record = json.loads((out / "episodes.json").read_text())
    assert [e["layout_seed"] for e in record["episodes"]] == [-3, -1]
    assert record["policy"] == "sampled" and record["max_steps"] == 30
    assert record["checkpoint"] == 4 and not record["checked_against_saved"]
    assert sorted(p.name for p in out.iterdir()) == ["episodes.json", "layout-1.png",
                                                     "layout-3.png"]


@pytest.mark.parametrize("args, message", [
    (["--cell", "p0.3_s0"], "no cell 'p0.3_s0' (cells are named like p0.5_s3; this run "
                            "folder has p in {0, 0.5, 1}, seeds 0-1)"),
    (["--cell", "p0_s5"], "no cell 'p0_s5'"),
    (["--cell", "nonsense"], "no cell 'nonsense'"),
    (["--cell", "p0_s0", "--checkpoint", "3"],
     "cell p0.0000_s0 has no checkpoint 3 (checkpoints: 2, 4)"),
    (["--cell", "p0_s0", "--layouts", "-1", "5"],
     "layout 5 is not an evaluation layout (the evaluation layouts are the seeds -1 to -4)"),
    (["--cell", "p0_s0", "--max-steps", "0"], "--max-steps: must be >= 1"),
])
def test_episodes_command_refuses_bad_input_in_one_line(run, tmp_path, capsys, args, message):
    assert main(["episodes", str(run), *args, "--out", str(tmp_path / "x")]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("mixreplay episodes: error: ")
    assert message in err
    assert not (tmp_path / "x").exists()


def test_episodes_command_needs_out_or_replay(run, capsys):
    assert main(["episodes", str(run), "--cell", "p0_s0"]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--out DIR is required (or --replay" in err
    assert main(["episodes", str(run), "--cell", "p0_s0", "--replay", "--fps", "0"]) == 1
    assert "--fps: must be > 0" in capsys.readouterr().err


def test_episodes_command_refuses_a_folder_that_is_no_run(tmp_path, capsys):
    assert main(["episodes", str(tmp_path), "--cell", "p0_s0", "--out", str(tmp_path / "x")]) == 1
    assert "not a study run folder" in capsys.readouterr().err


def test_report_section_breakdown_and_gallery(run, tmp_path, monkeypatch):
    from mixreplay.study.report import write_report
    from mixreplay.tasks.obstacle_nav import episodes as episodes_module

    copy = tmp_path / "run"
    # Without the cells' own replays (a run folder of older versions): replayed here.
    shutil.copytree(run, copy, ignore=shutil.ignore_patterns(
        "datasets", "work", "mixed", episodes_module.CELL_EPISODES_FILE))
    shutil.rmtree(copy / "report", ignore_errors=True)
    text = write_report(copy).read_text()
    section = text[text.index("## Where and how the agent fails"):]
    rows = [line for line in section.splitlines() if line.startswith("| 0 |")
            or line.startswith("| 1 |")]
    assert len(rows) >= 2
    first = rows[0].split(" | ")
    assert first[1] == "8"  # episodes: 2 seeds x 4 layouts
    # success + the five failure classes add up to 100 %
    assert sum(float(c.rstrip(" %")) for c in first[2:8]) == pytest.approx(100.0)
    rows_csv = (copy / "report" / "episodes.csv").read_text().splitlines()
    assert rows_csv[0].split(",")[:4] == ["cell", "p", "seed", "checkpoint"]
    assert len(rows_csv) == 1 + 6 * 4  # a row per cell (3 p x 2 seeds) and layout
    folder = copy / "report" / "episodes"
    assert (folder / "replay.safetensors").exists()
    for name in [s.split("](")[1].split(")")[0] for s in section.split("![")[1:]]:
        assert (copy / "report" / name).exists()  # the gallery's tiles and the figure

    # Made again: the kept replays are used (nothing replays), the section is the same.
    def refuse(*a, **k):
        raise AssertionError("replayed again")

    monkeypatch.setattr(episodes_module, "replay_checkpoints", refuse)
    monkeypatch.setattr(episodes_module, "certificates", refuse)
    assert write_report(copy).read_text() == text
    # A kept replay whose key no longer matches is replayed.
    meta = folder / "replay.json"
    kept = read_json(meta)
    kept["key"]["policy"] = "something else"
    write_json(meta, kept)
    with pytest.raises(AssertionError, match="replayed again"):
        write_report(copy)


def test_report_has_no_section_without_checkpoints(run, tmp_path):
    from mixreplay.study.report import write_report

    copy = tmp_path / "run"
    shutil.copytree(run, copy, ignore=shutil.ignore_patterns("datasets", "work", "mixed",
                                                             "checkpoints", "report"))
    assert "## Where and how the agent fails" not in write_report(copy).read_text()
