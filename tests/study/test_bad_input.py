"""Bad study and explore input is refused before any stage runs, naming the option or
file, and leaves no study.json behind."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from mixreplay.cli import main
from mixreplay.data.transition import SOURCE_DEMO, SOURCE_SELF, Transition
from mixreplay.env.core import EnvParams
from mixreplay.study.config import load_study_config
from mixreplay.study.preflight import check_study_inputs
from mixreplay.study.run_folder import StudyError
from mixreplay.tasks.obstacle_nav.datasets import write_transitions


def _transitions(n: int, flag: int) -> Transition:
    rng = np.random.default_rng(flag)
    obs_dim = EnvParams().obs_dim
    return Transition(
        obs=rng.normal(size=(n, obs_dim)).astype(np.float32),
        action=rng.dirichlet(np.ones(5), size=n).astype(np.float32),
        reward=-rng.uniform(size=n).astype(np.float32),
        next_obs=rng.normal(size=(n, obs_dim)).astype(np.float32),
        terminated=np.zeros(n, bool), truncated=(np.arange(n) % 25) == 24,
        source=np.full(n, flag, np.int8))


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory):
    root = tmp_path_factory.mktemp("data")
    write_transitions("test/demos-v0", _transitions(50, SOURCE_DEMO), source="scripted",
                      data_dir=root)
    write_transitions("test/explo-v0", _transitions(50, SOURCE_SELF), source="self-exploration",
                      data_dir=root)
    return root


def _study(out, *extra) -> int:
    return main(["study", "--preset", "quick", "--out", str(out), "--no-report", *extra])


@pytest.mark.parametrize(("demos", "expect"), [
    ("../../etc", "must look like"),
    ("mixreplay/nope-v0", "not found"),
])
def test_bad_dataset_ids_are_refused_before_any_stage(data_dir, tmp_path, capsys, demos, expect):
    out = tmp_path / "run"
    assert _study(out, "--demos", demos, "--exploration", "test/explo-v0",
                  "--data-dir", str(data_dir)) == 1
    err = capsys.readouterr().err
    assert "--demos" in err and expect in err, err
    assert err.count("\n") == 1  # one line
    assert not (out / "study.json").exists() and not (out / "stages").exists()


def test_swapped_sources_are_refused_unless_allowed(data_dir, tmp_path, capsys):
    out = tmp_path / "run"
    swapped = ["--demos", "test/explo-v0", "--exploration", "test/demos-v0",
               "--data-dir", str(data_dir)]
    assert _study(out, *swapped) == 1
    err = capsys.readouterr().err
    assert "source is 'self-exploration'" in err and "--allow-source-mismatch" in err, err
    assert not (out / "study.json").exists()
    cfg = load_study_config("quick", None, {"demos": "test/explo-v0",
                                            "exploration": "test/demos-v0",
                                            "data_dir": str(data_dir),
                                            "allow_source_mismatch": True})
    assert check_study_inputs(cfg, out) == {"demos": "self-exploration",
                                            "exploration": "scripted"}


def test_sizes_beyond_the_limits_are_refused(tmp_path, capsys):
    out = tmp_path / "run"
    assert _study(out, "--eval-layouts", "3000000000") == 2
    assert "at most 2147483647" in capsys.readouterr().err
    toml = tmp_path / "big.toml"
    toml.write_text("seeds = 1000000000000\n")
    assert _study(out, "--config", str(toml)) == 2
    err = capsys.readouterr().err
    assert str(toml) in err and "seeds" in err and "at most" in err, err
    toml.write_text("[learner]\nhidden = [100000000, 100000000]\n")
    assert _study(out, "--config", str(toml)) == 2
    assert "GiB" in capsys.readouterr().err
    assert not out.exists() or not (out / "study.json").exists()


def test_bad_out_and_config_paths_are_one_line(tmp_path, capsys):
    a_file = tmp_path / "file"
    a_file.write_text("x")
    for out in (a_file, a_file / "sub"):
        assert _study(out) == 1
        err = capsys.readouterr().err
        assert err.startswith("mixreplay study: error: --out") and str(out) in err, err
        assert err.count("\n") == 1
    bad = tmp_path / "latin1.toml"
    bad.write_bytes(b"seeds = 2 # \xe9t\xe9\n")
    for config, expect in ((tmp_path, "is a folder"), (bad, "not UTF-8")):
        assert _study(tmp_path / "run", "--config", str(config)) == 2
        err = capsys.readouterr().err
        assert str(config) in err and expect in err, err


def test_explore_checks_options_and_outputs_before_training(tmp_path, capsys):
    a_file = tmp_path / "file"
    a_file.write_text("x")
    explore = ["explore", "--transitions", "100", "--data-dir", str(tmp_path / "d")]
    cases = [
        (["--out", str(a_file)], "--out"),
        (["--out", str(tmp_path / "w"), "--data-dir", str(a_file)], "--data-dir"),
        (["--out", str(tmp_path / "w"), "--lr", "-1"], "--lr: invalid value -1.0"),
        (["--out", str(tmp_path / "w"), "--hidden", "100000000,100000000"], "GiB"),
    ]
    for extra, expect in cases:
        assert main([*explore, *extra]) == 2
        err = capsys.readouterr().err
        assert expect in err and "LearnerConfig" not in err, err
    assert not (tmp_path / "d" / "mixreplay").exists()


def test_explore_with_no_successes_says_so(tmp_path, capsys, monkeypatch):
    from mixreplay.tasks.obstacle_nav import self_exploration

    def fake(**kw):
        return self_exploration.ExploreResult(tmp_path, tmp_path / "a", "0" * 64, 2, 4, 100, 0.0,
                                              math.nan, 3, 3, 0.0)

    monkeypatch.setattr(self_exploration, "run_explore", fake)
    assert main(["explore", "--out", str(tmp_path / "w"), "--data-dir", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "no successes" in out and "nan" not in out, out


def test_run_folder_in_use_is_refused(tmp_path):
    from mixreplay.fileio import hold_lock

    out = tmp_path / "run"
    out.mkdir()
    holder = hold_lock(out / ".lock", "held", error=StudyError)
    cfg = load_study_config("quick")
    from mixreplay.study.runner import run_study

    with pytest.raises(StudyError, match="in use by another `mixreplay study`"):
        run_study(cfg, out, show_progress=False)
    holder.close()
    assert not (out / "study.json").exists()


def test_lock_of_a_killed_study_does_not_block(tmp_path, data_dir):
    import signal
    import subprocess
    import sys

    from mixreplay.study.runner import run_study

    out = tmp_path / "run"
    out.mkdir()
    code = ("import sys, time; from mixreplay.fileio import hold_lock; "
            "h = hold_lock(sys.argv[1], 'held', error=RuntimeError); print('locked', flush=True); "
            "time.sleep(120)")
    holder = subprocess.Popen([sys.executable, "-c", code, str(out / ".lock")],
                              stdout=subprocess.PIPE, text=True)
    assert holder.stdout.readline().strip() == "locked"
    cfg = load_study_config("quick", None, {"demos": "mixreplay/nope-v0",
                                            "data_dir": str(data_dir)})
    with pytest.raises(StudyError, match="in use"):
        run_study(cfg, out, show_progress=False)
    holder.send_signal(signal.SIGKILL)
    holder.wait()
    assert (out / ".lock").exists()  # the file stays; its lock died with the process
    with pytest.raises(StudyError, match="not found"):  # past the lock, to the inputs
        run_study(cfg, out, show_progress=False)


@pytest.mark.parametrize(("option", "value"), [
    ("--buffer-size", "1000000000000"),
    ("--batch-size", "100000000000"),
    ("--exploration-transitions", "1000000000000"),
    ("--demo-transitions", "1000000000000"),
])
def test_sizes_that_cannot_be_allocated_are_refused_before_anything_runs(
        tmp_path, capsys, option, value):
    out = tmp_path / "run"
    started = time.monotonic()
    assert _study(out, option, value) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"mixreplay study: error: {option}: at most 2147483647"), err
    assert value in err and err.count("\n") == 1, err
    assert time.monotonic() - started < 5
    assert not out.exists()


def test_sizes_beyond_the_memory_are_refused_naming_what_they_need(tmp_path, capsys,
                                                                    monkeypatch):
    from mixreplay import fileio

    monkeypatch.setattr(fileio, "available_memory", lambda: 2 * 10**9)  # 2 GB free
    out = tmp_path / "run"
    # 20M slots of 203 bytes each: 4.1 GB; the other sizes fit.
    assert _study(out, "--buffer-size", "20000000") == 1
    err = capsys.readouterr().err
    assert err.startswith("mixreplay study: error: --buffer-size 20000000: needs about 4.1 GB "
                          "of memory"), err
    assert "2.0 GB is available" in err and err.count("\n") == 1, err
    assert not out.exists()
    for option, value in (("--batch-size", "10000000"), ("--demo-transitions", "20000000"),
                          ("--exploration-transitions", "20000000")):
        assert _study(out, option, value) == 1
        err = capsys.readouterr().err
        assert err.startswith(f"mixreplay study: error: {option} {value}: needs about "), err
        assert not out.exists()
