"""`mixreplay rollout`: outputs on disk, agreement with the oracle, resume, bad options."""

import json

import numpy as np
import pytest

from mixreplay.cli import main
from mixreplay.env import core, hard_disk_oracle, rollout


def test_rollout_writes_summary_and_png_and_resumes(tmp_path, monkeypatch, capsys):
    out = tmp_path / "run"
    assert main(["rollout", "--out", str(out), "--layouts", "6", "--seed", "1",
                 "--max-steps", "20"]) == 0
    printed = capsys.readouterr().out
    for label in ("success rate", "mean steps", "solvable fraction", "min steps"):
        assert label in printed
    summary = json.loads((out / "summary.json").read_text())
    assert summary["layouts"] == 6 and summary["seed"] == 1 and summary["max_steps"] == 20
    assert summary["env_params"]["max_steps"] == 20

    seeds = rollout.layout_seeds_for(1, 6)
    assert len(set(seeds.tolist())) == 6
    plans = [hard_disk_oracle.plan_seed(int(s), core.EnvParams()) for s in seeds]
    solvable = [p for p in plans if p.solvable]
    assert summary["solvable_fraction"] == pytest.approx(len(solvable) / 6)
    if solvable:
        assert summary["mean_min_steps_solvable"] == pytest.approx(
            np.mean([p.min_steps for p in solvable]))
    assert 0.0 <= summary["success_rate"] <= 1.0
    assert summary["successes"] == round(summary["success_rate"] * 6)
    if summary["successes"] == 0:
        assert summary["mean_steps_success"] is None
    else:
        assert 1 <= summary["mean_steps_success"] <= 20

    (chunk,) = (out / "chunks").glob("*/chunk_00000.npz")
    with np.load(chunk, allow_pickle=False) as z:
        np.testing.assert_array_equal(z["layout_seed"], seeds)
        steps, success = z["steps"], z["success"]
    assert np.all(steps[~success] == 20) and np.all(steps[success] <= 20)

    png = out / "layout.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    if summary["plotted_layout_seed"] is not None:
        assert hard_disk_oracle.plan_seed(summary["plotted_layout_seed"], core.EnvParams()).solvable

    # Run again: the finished chunk is reused, not recomputed; same summary.
    def no_recompute(*args, **kwargs):
        raise AssertionError("chunk recomputed")

    monkeypatch.setattr(rollout, "_run_chunk", no_recompute)
    assert main(["rollout", "--out", str(out), "--layouts", "6", "--seed", "1",
                 "--max-steps", "20"]) == 0
    assert json.loads((out / "summary.json").read_text()) == summary


def test_two_seeds_give_different_layouts():
    assert not np.array_equal(rollout.layout_seeds_for(0, 20), rollout.layout_seeds_for(1, 20))
    np.testing.assert_array_equal(rollout.layout_seeds_for(3, 20), rollout.layout_seeds_for(3, 20))


@pytest.mark.parametrize("bad", [["--layouts", "0"], ["--layouts", "x"], ["--seed", "-1"],
                                 ["--max-steps", "0"]])
def test_bad_options_exit_2_naming_the_option(tmp_path, capsys, bad):
    with pytest.raises(SystemExit) as exc:
        main(["rollout", "--out", str(tmp_path / "o"), *bad])
    assert exc.value.code == 2
    assert bad[0] in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_out_that_is_a_file_is_refused_and_kept(tmp_path, capsys):
    target = tmp_path / "precious.txt"
    target.write_text("keep me")
    assert main(["rollout", "--out", str(target), "--layouts", "2"]) == 2
    assert "--out" in capsys.readouterr().err
    assert target.read_text() == "keep me"


@pytest.mark.parametrize("bad, limit", [
    (["--layouts", "99999999999999999999"], "2147483647"),  # distinct layouts
    (["--max-steps", "99999999999"], "100000"),
    (["--seed", str(2**32)], str(2**32 - 1)),  # the action key's 32 bits
])
def test_huge_values_are_refused_with_the_limit_and_leave_nothing(tmp_path, capsys, bad, limit):
    out = tmp_path / "o"
    with pytest.raises(SystemExit) as exc:
        main(["rollout", "--out", str(out), *bad])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert bad[0] in err and limit in err and "Traceback" not in err
    assert not out.exists()  # no empty chunks/ left behind


def test_layouts_that_do_not_fit_in_memory_are_refused(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(rollout, "available_memory", lambda: 2 * 10**9)
    fit = rollout.layouts_that_fit(2 * 10**9)
    assert rollout.memory_needed(fit) <= 2 * 10**9 < rollout.memory_needed(fit + 1)
    out = tmp_path / "o"
    assert main(["rollout", "--out", str(out), "--layouts", str(fit + 1)]) == 2
    err = capsys.readouterr().err
    assert "--layouts" in err and "GB of memory" in err and f"at most {fit} layouts" in err
    assert not out.exists()


def test_unwritable_out_is_refused_before_any_work(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("keep me")
    assert main(["rollout", "--out", str(blocker / "sub" / "run"), "--layouts", "2"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"error: --out: {blocker}: exists and is not a directory"
    assert blocker.read_text() == "keep me"
