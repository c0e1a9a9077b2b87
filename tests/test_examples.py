"""Every script in examples/ runs (at tiny sizes, into a temporary folder) and prints
what its docstring says: each check reads the script's last output line, a JSON object."""

from __future__ import annotations

import ast
import json
import os
import subprocess
import sys
import tomllib
from pathlib import Path

import matplotlib.image as mpimg
import pytest

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"


def run_example(name: str, *args: str, cwd: Path, env: dict[str, str] | None = None) -> dict:
    out = subprocess.run([sys.executable, str(EXAMPLES / name), *args], cwd=cwd,
                         env={**os.environ, **(env or {})}, capture_output=True, text=True,
                         timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize("script", sorted(p.name for p in EXAMPLES.glob("*.py")))
def test_every_example_says_what_it_shows(script):
    doc = ast.get_docstring(ast.parse((EXAMPLES / script).read_text()))
    assert doc and len(doc.splitlines()) >= 3, f"{script}: a docstring saying what it shows"
    assert f"examples/{script}" in doc, f"{script}: the docstring shows how to run it"


def test_gym_env(tmp_path):
    out = run_example("gym_env.py", "--out", str(tmp_path / "out"), "--num-envs", "8",
                      "--steps", "30", cwd=tmp_path)
    assert out["layout_seed"] == 42
    assert 1 <= out["episode_steps"] <= 25
    assert out["episode_steps"] == 25 or out["success"]  # ends at the goal or the time limit
    assert out["episode_return"] < 0  # the reward is minus the distance to the goal
    frame = mpimg.imread(out["frame"])
    assert frame.shape[:2] == (400, 400) and out["frame_shape"] == [400, 400, 3]
    assert out["vector_obs_shape"] == [8, 22]
    # 8 environments x 30 steps: every one finished at least once (episodes last <= 25 steps)
    assert out["vector_episodes_finished"] >= 8


def test_jax_rollout(tmp_path):
    out = run_example("jax_rollout.py", "--num-envs", "32", "--steps", "60", cwd=tmp_path)
    assert out["env_steps"] == 32 * 60
    assert out["episodes_finished"] >= 32
    # pushing at the goal solves most layouts (a random policy: a few percent)
    assert out["success_rate"] > 0.5
    assert out["steps_per_second"] > 0
    assert list(tmp_path.iterdir()) == []


def test_mix_and_train(tmp_path):
    data = tmp_path / "data"
    out = run_example("mix_and_train.py", "--out", str(data), "--transitions", "600",
                      "--updates", "40", "--batch-size", "64", "--eval-layouts", "8",
                      cwd=tmp_path, env={"MIXREPLAY_EXAMPLE_FULL": "0"})
    assert out["demo_transitions"] >= 600 and out["self_transitions"] >= 600
    assert out["buffer_slots"] == min(out["demo_transitions"], out["self_transitions"])
    assert 0.4 < out["demo_fraction"] < 0.6 and 0.4 < out["batch_demo_fraction"] < 0.6
    assert out["updates"] == 40
    assert out["critic_loss_last"] >= 0
    assert out["eval_layouts"] == 8 and 0 <= out["success_rate"] <= 1
    for dataset, source in (("scripted-v0", "scripted"), ("random-v0", "self-exploration")):
        meta = json.loads((data / "mixreplay" / dataset / "data" / "metadata.json").read_text())
        assert meta["mixreplay"]["source"] == source
    assert sorted(p.name for p in tmp_path.iterdir()) == ["data"]


def test_mix_and_train_full_size_is_one_switch():
    """MIXREPLAY_EXAMPLE_FULL=1 selects the study's sizes (read, not run: it takes minutes)."""
    out = subprocess.run([sys.executable, str(EXAMPLES / "mix_and_train.py"), "--help"],
                         env={**os.environ, "MIXREPLAY_EXAMPLE_FULL": "1"},
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0
    assert "--transitions TRANSITIONS" in out.stdout
    source = (EXAMPLES / "mix_and_train.py").read_text()
    assert '"transitions": 100_000' in source


def test_custom_study(tmp_path):
    settings = tomllib.loads((EXAMPLES / "custom_study.toml").read_text())
    out = run_example("run_custom_study.py", "--out", str(tmp_path / "run"), cwd=tmp_path)
    assert out["demonstrator"] == settings["demonstrator"] == "human-like"
    assert out["twin_critics"] is settings["learner"]["twin_critics"] is True
    assert out["episodes"] == 4  # the tiny override of the file's 500
    assert out["ratios"] == settings["ratios"]
    assert out["cells"] == [f"p{p:.4f}_s0" for p in settings["ratios"]]
    assert out["mixed_demo_fraction"]["p0.0000_s0"] == 0
    assert out["mixed_demo_fraction"]["p1.0000_s0"] == 1
    report = Path(out["report"])
    assert report.is_file() and "p=0.5" in report.read_text().replace(" = ", "=")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]
