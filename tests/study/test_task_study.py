"""The study on a task other than ObstacleNav, end to end (gymnax's MountainCarContinuous:
JAX-native, so a tiny study takes seconds), and its refusals before anything runs."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from _require import require_import

require_import("gymnax", "needs gymnax (pip install -e '.[gymnax]')")

ENV = "gymnax/MountainCarContinuous-v0"
TINY = """
env = "gymnax/MountainCarContinuous-v0"
ratios = [0.0, 1.0]
seeds = 1
episodes = 4
checkpoint_every = 2
exploration_transitions = 2000
demo_transitions = 2000
buffer_size = 2000
eval_layouts = 3
batch_size = 16
updates_per_episode = 2
learning_starts = 500
workers = 1
[learner]
hidden = [16, 16]
lr = 0.001
gamma = 0.99
twin_critics = true
policy_delay = 2
box_target_noise = 0.2
logit_penalty = 0.0
"""


def _study(tmp_path: Path, *args: str, config: str = TINY) -> subprocess.CompletedProcess:
    toml = tmp_path / "tiny.toml"
    toml.write_text(config)
    env = {**os.environ, "MIXREPLAY_DATA_DIR": str(tmp_path / "data")}
    return subprocess.run([sys.executable, "-m", "mixreplay.cli", "study", "--config",
                           str(toml), *args], capture_output=True, text=True, env=env,
                          timeout=600)


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> Path:
    tmp = tmp_path_factory.mktemp("task")
    done = _study(tmp, "--out", str(tmp / "run"))
    assert done.returncode == 0, done.stderr[-3000:]
    return tmp / "run"


def test_stages_read_the_task_datasets(run):
    demos = json.loads((run / "stages" / "demos.json").read_text())
    exploration = json.loads((run / "stages" / "exploration.json").read_text())
    assert (demos["kind"], demos["env"], demos["info"]["demonstrator"]) == (
        "minari", ENV, "energy")
    assert demos["info"]["transitions"] >= 2000
    # the energy demonstrator reaches the flag in every episode
    assert demos["info"]["successes"] == demos["info"]["episodes"] > 0
    assert exploration["kind"] == "transitions"
    assert (run / "datasets" / "mixreplay__study-exploration-s0-v0.safetensors").is_file()
    layouts = json.loads((run / "stages" / "eval_layouts.json").read_text())
    assert layouts["env"] == ENV and len(layouts["seeds"]) == 3
    assert layouts["physics_solved"] is None


def test_results_record_the_return(run):
    result = json.loads((run / "cells" / "p1.0000_s0" / "result.json").read_text())
    assert result["fingerprint"]["env"] == ENV
    last = result["evaluation"][-1]
    chunk = json.loads((run / "cells" / "p1.0000_s0" / "chunks" / "ep000004.json").read_text())
    returns = chunk["eval_layouts"]["return"]
    assert len(returns) == 3
    assert last["mean_return"] == pytest.approx(sum(returns) / 3)
    assert last["success_rate"] == 100 * sum(chunk["eval_layouts"]["success"]) / 3


def test_report_shows_the_task(run):
    md = (run / "report" / "report.md").read_text()
    assert f"- task: **{ENV}** (JAX-native; box actions of width 1; episodes of at most 999 " \
           "steps)" in md
    assert "| p | seeds | final success % | final mean return | final mean steps |" in md
    assert "hard-disk" not in md.split("## Headline")[1]
    assert (run / "report" / "return.png").is_file()
    assert not (run / "report" / "success_solvable.png").exists()


def test_a_recomputed_cell_is_identical(run, tmp_path):
    import shutil

    before = (run / "cells" / "p0.0000_s0" / "result.json").read_bytes()
    copy = tmp_path / "run"
    shutil.copytree(run, copy)
    shutil.rmtree(copy / "cells" / "p0.0000_s0")
    done = _study(tmp_path, "--out", str(copy), "--no-report", "--reuse-changed")
    assert done.returncode == 0, done.stderr[-3000:]
    assert (copy / "cells" / "p0.0000_s0" / "result.json").read_bytes() == before


@pytest.mark.parametrize("args, message", [
    (["--env", "LunarLander-v3"], "action space Discrete(4) is not supported"),
    (["--env", "MountainCarContinuous-v9"], "close: "),
    (["--alignment", "canonical"], "alignment: 'canonical' maps ObstacleNav's key actions"),
    (["--demonstrator", "heuristic"], "demonstrator: 'heuristic' is not one of task "
                                      "gymnax/MountainCarContinuous-v0's (energy)"),
    (["--success", "return>=x"], "allowed forms are info:KEY, terminated"),
    (["--demos", "nobody/nothing-v0"], "--demos: "),
])
def test_refused_before_anything_is_written(tmp_path, args, message, monkeypatch, capsys):
    # `mixreplay study` in this process (refusals need no worker: no second JAX start-up)
    from mixreplay.cli import main

    out = tmp_path / "out"
    toml = tmp_path / "tiny.toml"
    toml.write_text(TINY)
    monkeypatch.setenv("MIXREPLAY_DATA_DIR", str(tmp_path / "data"))
    try:
        code = main(["study", "--config", str(toml), "--out", str(out), *args])
    except SystemExit as e:  # a command-line error: argparse exits
        code = e.code
    stderr = capsys.readouterr().err
    assert code != 0
    assert message in stderr, stderr[-2000:]
    assert len(stderr.strip().splitlines()) <= 3
    assert not (out / "stages").exists() and not (out / "cells").exists()


def test_overview_states_each_runs_verdicts(run, tmp_path, capsys):
    from mixreplay.cli import main  # `mixreplay report`, in this process

    page = tmp_path / "claims.md"
    assert main(["report", str(run), str(run), "--overview", str(page), "--title",
                 "Claims"]) == 0, capsys.readouterr().err[-2000:]
    text = page.read_text()
    claims = json.loads((run / "report" / "claims.json").read_text())
    assert text.startswith("# Claims\n")
    assert f"| run | {ENV} | deterministic | 0, 1 | 1 |" in text
    for c in claims[:4]:
        assert f"| {c['claim']} | {c['verdict']} | {c['verdict']} |" in text
    capsys.readouterr()
    assert main(["report", str(run), str(run)]) == 1
    assert "give one run folder (got 2" in capsys.readouterr().err
