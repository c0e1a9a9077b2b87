"""The `mixreplay` command's exit codes: 0 done, 1 a refused state (every MixreplayError
class), 2 bad options, 130 Ctrl-C; a bug keeps its traceback."""

from __future__ import annotations

import importlib

import pytest

from mixreplay import cli
from mixreplay.errors import MixreplayError


def _error_classes() -> list[type[MixreplayError]]:
    """Every MixreplayError subclass of the package (the modules of every command loaded)."""
    for module in (*[m for m, _ in cli.COMMANDS.values()], "mixreplay.agent.checkpoint",
                   "mixreplay.fileio", "mixreplay.data.mixing", "mixreplay.data.datasets",
                   "mixreplay.options", "mixreplay.study.run_folder"):
        importlib.import_module(module)
    seen, todo = [], [MixreplayError]
    while todo:
        for sub in todo.pop().__subclasses__():
            if sub not in seen:
                seen.append(sub)
                todo.append(sub)
    return seen


ERRORS = _error_classes()


def test_every_error_class_is_found():
    names = {c.__name__ for c in ERRORS}
    assert {"ConfigError", "CheckpointError", "FileFormatError", "MixingError", "DatasetError",
            "ReportError", "StudyError", "ExploreError"} <= names


@pytest.mark.parametrize("error", ERRORS, ids=lambda c: c.__name__)
def test_each_error_class_exits_1_with_its_message(error, monkeypatch, capsys):
    def fail(args):
        raise error("run_dir/study.json: field 'ratios' is wrong")

    monkeypatch.setattr("mixreplay.study.report.cli.run", fail)
    assert cli.main(["report", "some/run"]) == 1
    err = capsys.readouterr().err
    assert err == "mixreplay report: error: run_dir/study.json: field 'ratios' is wrong\n"


def test_ctrl_c_exits_130_and_a_bug_keeps_its_traceback(monkeypatch, capsys):
    def interrupted(args):
        raise KeyboardInterrupt

    monkeypatch.setattr("mixreplay.study.report.cli.run", interrupted)
    assert cli.main(["report", "x"]) == 130
    assert "interrupted; finished work is saved" in capsys.readouterr().err

    def bug(args):
        raise ZeroDivisionError("a bug")

    monkeypatch.setattr("mixreplay.study.report.cli.run", bug)
    with pytest.raises(ZeroDivisionError, match="a bug"):
        cli.main(["report", "x"])


@pytest.mark.parametrize("argv", [[], ["nonsense"], ["report"], ["study"],
                                  ["study", "--out", "x", "--preset", "huge"],
                                  ["explore", "--transitions", "many"]])
def test_bad_command_lines_exit_2(argv, capsys):
    with pytest.raises(SystemExit) as e:
        cli.main(argv)
    assert e.value.code == 2
    assert "usage: mixreplay" in capsys.readouterr().err


def test_real_refusals_exit_1_or_2(tmp_path, capsys):
    # report of a folder that is not a run folder: a refused state (1), the file named
    assert cli.main(["report", str(tmp_path)]) == 1
    assert "study.json" in capsys.readouterr().err
    # report of a run folder whose config file is not JSON
    (tmp_path / "study.json").write_text("{not json")
    assert cli.main(["report", str(tmp_path)]) == 1
    assert "study.json" in capsys.readouterr().err
    # a bad option value is refused before anything runs (2), naming the option
    out = tmp_path / "run"
    assert cli.main(["study", "--out", str(out), "--ratios", "0,1.5"]) == 2
    assert "ratios" in capsys.readouterr().err and not out.exists()
    bad_toml = tmp_path / "bad.toml"
    bad_toml.write_text("seeds = 'three'\n")
    assert cli.main(["study", "--out", str(out), "--config", str(bad_toml)]) == 2
    assert "seeds" in capsys.readouterr().err and not out.exists()
    assert cli.main(["demos", "--count", "0", "--data-dir", str(tmp_path)]) == 2
    assert "--count" in capsys.readouterr().err
    assert cli.main(["record", "--operator", " ", "--data-dir", str(tmp_path)]) == 2
    assert "--operator" in capsys.readouterr().err
