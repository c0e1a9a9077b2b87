"""`mixreplay explore` end to end: Ctrl-C in a real process (exit 130, work kept), the
same command resumes to the end (exit 0), what it prints and saves, and its refusals."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time

import numpy as np
import pytest
from _cli import interruptible_cli

from mixreplay import cli

TINY = ["--transitions", "3000", "--seed", "3", "--eval-layouts", "4", "--checkpoint-every", "2",
        "--updates-per-episode", "2", "--learning-starts", "64", "--batch-size", "32",
        "--hidden", "16,16"]


def _argv(tmp_path, dataset="test/explore-cli-v0", *extra):
    return ["explore", *TINY, "--dataset", dataset, "--data-dir", str(tmp_path / "data"),
            "--out", str(tmp_path / "work"), *extra]


def test_explore_cli_ctrl_c_then_resume_then_refusals(tmp_path, capsys):
    from mixreplay.tasks.obstacle_nav.datasets import load_transitions

    work = tmp_path / "work"
    env = {**os.environ, "MIXREPLAY_PROGRESS": "0"}
    proc = subprocess.Popen(interruptible_cli(*_argv(tmp_path)), env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    progress = work / "progress.json"
    deadline = time.time() + 300
    while not progress.exists() and proc.poll() is None and time.time() < deadline:
        time.sleep(0.01)
    assert proc.poll() is None, proc.communicate()[1][-2000:]
    proc.send_signal(signal.SIGINT)  # Ctrl-C once a chunk is committed
    out, err = proc.communicate(timeout=120)
    if proc.returncode == 0:  # the last chunk was committed before the signal arrived
        pytest.fail("the run finished before Ctrl-C; make TINY longer")
    assert proc.returncode == 130, err[-2000:]
    assert "interrupted; finished work is saved" in err
    saved = json.loads(progress.read_text())
    assert saved["chunks"] >= 1 and saved["collected"] < 3000
    assert not (tmp_path / "data" / "test" / "explore-cli-v0").exists()

    # the same command resumes from the saved chunks and finishes
    assert cli.main(_argv(tmp_path)) == 0
    printed = capsys.readouterr().out
    after = json.loads(progress.read_text())
    assert after["history"][: saved["chunks"]] == saved["history"]  # kept, not redone
    data, meta = load_transitions("test/explore-cli-v0", data_dir=tmp_path / "data")
    assert data.size == 3000 and meta["source"] == "self-exploration"
    lines = dict(line.split(": ", 1) for line in printed.splitlines() if ": " in line)
    assert lines["dataset"].endswith("explore-cli-v0")
    assert meta["agent_sha256"] in lines["agent checkpoint"]
    assert f"success {meta['eval_success_rate']:.1f}%" in printed
    assert "on 4 fixed layouts" in printed
    assert (work / "agent.msgpack").read_bytes() == (
        tmp_path / "data" / "test" / "explore-cli-v0" / "agent.msgpack").read_bytes()

    # refusals: exit 2, the option named, nothing already saved destroyed
    before = data
    assert cli.main(_argv(tmp_path)) == 2  # the dataset exists
    assert "--overwrite" in capsys.readouterr().err
    assert cli.main(_argv(tmp_path, "test/other-v0", "--episodes", "5")) == 2
    assert "--episodes" in capsys.readouterr().err
    assert cli.main(_argv(tmp_path, "test/other-v0", "--eval-layouts", "0")) == 2
    assert "--eval-layouts" in capsys.readouterr().err
    assert cli.main(_argv(tmp_path, "test/other-v0", "--mode", "fixed")) == 2
    assert "--mode" in capsys.readouterr().err
    assert cli.main(_argv(tmp_path, "test/other-v0", "--tau", "0")) == 2
    assert "tau" in capsys.readouterr().err
    # other settings in the same work folder: refused, naming the folder
    assert cli.main(_argv(tmp_path, "test/other-v0", "--seed", "4")) == 2
    assert "different exploration run" in capsys.readouterr().err
    again, _ = load_transitions("test/explore-cli-v0", data_dir=tmp_path / "data")
    for a, b in zip(before, again, strict=True):
        np.testing.assert_array_equal(a, b)
