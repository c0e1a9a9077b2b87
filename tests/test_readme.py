"""The README: every ```python block runs as written (in order, one namespace, as a reader
continuing from block to block would), and the front page keeps its shape and links."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np

from mixreplay.data.transition import SOURCE_DEMO, SOURCE_SELF, Transition
from mixreplay.tasks.obstacle_nav.datasets import load_transitions, write_transitions

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
FENCE = re.compile(r"^```(\w*)\n(.*?)^```", re.M | re.S)


def blocks(lang: str) -> list[str]:
    return [body for kind, body in FENCE.findall(README.read_text()) if kind == lang]


def _episodes(rng: np.random.Generator, n_episodes: int, source: int) -> Transition:
    """Whole 25-step episodes of plausible shape and range (the loader's checks)."""
    n = 25 * n_episodes
    obs = rng.normal(size=(n, 22)).astype(np.float32)
    truncated = np.zeros(n, bool)
    truncated[24::25] = True
    return Transition(obs, rng.uniform(size=(n, 5)).astype(np.float32),
                      -np.abs(rng.normal(size=n)).astype(np.float32),
                      rng.normal(size=(n, 22)).astype(np.float32), np.zeros(n, bool),
                      truncated, np.full(n, source, np.int8))


def test_python_blocks_run_as_written(tmp_path):
    """The two datasets the README's shell commands make, small, then every block."""
    data = tmp_path / "data"
    rng = np.random.default_rng(0)
    write_transitions("mixreplay/scripted-v0", _episodes(rng, 40, SOURCE_DEMO),
                      source="scripted", data_dir=data)
    write_transitions("mixreplay/self-exploration-v0", _episodes(rng, 48, SOURCE_SELF),
                      source="self-exploration", data_dir=data)
    assert load_transitions("mixreplay/scripted-v0", data_dir=data)[0].size == 1000

    code = blocks("python")
    assert len(code) >= 3, "the README shows the env, the mixing and the learner"
    env = {**os.environ, "MIXREPLAY_DATA_DIR": str(data)}
    out = subprocess.run([sys.executable, "-c", "\n".join(code)], cwd=tmp_path, env=env,
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    lines = out.stdout.splitlines()

    success, path_length = lines[0].split()
    assert success in ("True", "False") and float(path_length) > 0

    (fraction,) = [float(m.group(1)) for line in lines
                   if (m := re.fullmatch(r"(\d\.\d\d) of the slots are demonstrations", line))]
    assert 0.4 < fraction < 0.6  # 1,000 slots, each a demonstration with probability 0.5

    (loss_line,) = [line for line in lines if line.startswith("critic loss")]
    loss, updates = re.fullmatch(r"critic loss (\S+) after (\d+) updates", loss_line).groups()
    assert np.isfinite(float(loss)) and int(updates) == 50
    assert sorted(p.name for p in tmp_path.iterdir()) == ["data"]  # the blocks wrote nothing


def test_front_page_shape():
    text = README.read_text()
    lines = text.splitlines()
    assert len(lines) <= 200
    first_code = next(i for i, line in enumerate(lines) if line.startswith("```"))
    assert first_code < 30
    assert "make reproduce" in text and "make test" in text and "2107.06840" in text
    assert not re.search(r"\bissues?\b|#\d+", text, re.I)


def test_local_links_exist():
    """Links into the repository resolve (the docs site's own pages are built by Sphinx)."""
    targets = re.findall(r"\]\(([^)#]+)\)", README.read_text())
    local = [t for t in targets if not re.match(r"[a-z]+://", t)]
    assert "LICENSE" in local and "examples/mix_and_train.py" in local
    for target in local:
        assert (ROOT / target).exists(), target


def test_results_at_a_glance_are_the_generated_pages_numbers():
    """Each line of 'Results at a glance' names its results page, and every decimal
    number on the line is on that page (the pages are written by `mixreplay report
    --docs`), so the front page cannot drift from the results."""
    text = README.read_text()
    section = text[text.index("## Results at a glance"):text.index("## The environment")]
    bullets = [line for line in section.splitlines() if line.startswith("- ")]
    assert len(bullets) >= 3
    for line in bullets:
        pages = set(re.findall(r"\]\((docs/results/[\w-]+\.md)\)", line))
        assert pages, f"no results page named: {line}"
        page_text = " ".join((ROOT / page).read_text() for page in pages)
        for number in re.findall(r"(?<![\w.])\d+\.\d+", line):
            assert re.search(rf"(?<![\w.]){re.escape(number)}(?![\d])", page_text), (
                f"{number} of '{line[:60]}...' is not on {sorted(pages)}")
