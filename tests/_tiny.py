"""Settings of the tiny studies the end-to-end tests run (seconds per study on 2 cores),
and one such study shared by the test files that only read it (`shared_run`)."""

from __future__ import annotations

import fcntl
import hashlib
import os
import shutil
from pathlib import Path


def tiny_toml(*, ratios: tuple[float, ...] = (0.0, 1.0), seeds: int = 2, episodes: int = 4,
              updates_per_episode: int = 2) -> str:
    """A study TOML: small datasets, buffer, batch and networks, one worker."""
    return f"""
ratios = [{", ".join(repr(float(p)) for p in ratios)}]
seeds = {seeds}
episodes = {episodes}
checkpoint_every = 2
exploration_transitions = 200
demo_transitions = 200
buffer_size = 200
eval_layouts = 4
batch_size = 16
updates_per_episode = {updates_per_episode}
workers = 1
[learner]
hidden = [16, 16]
"""


STUDY = tiny_toml(ratios=(0.0, 1.0), seeds=2, episodes=24, updates_per_episode=2)
"""test_study.py's tiny study, also the local reference of test_ray_backend.py (`shared_run`)."""

THREE_RATIOS = tiny_toml(ratios=(0.0, 0.5, 1.0), seeds=2, episodes=4, updates_per_episode=2)
"""test_study_variants.py's settings without their variants: its plain study, also the
run whose results page test_docs_page.py checks and whose checkpoints the episode tests
replay (`shared_run`)."""

EPISODES_STUDY = THREE_RATIOS
"""The tiny study whose checkpoints the episode tests replay (test_episodes.py,
test_episodes_checkpoints.py, test_episode_player.py): THREE_RATIOS's run, made once
per pytest run (`shared_run`)."""


def shared_run(tmp_path_factory, toml: str) -> Path:
    """The run folder of the tiny study `toml` (the quick preset, with its report), made
    once per pytest run: the first test file that asks runs it, the others, in this
    process or in another pytest-xdist worker, wait for it and read the same folder. A
    test must not change it (tests that do change a copy)."""
    from mixreplay.study.config import load_study_config
    from mixreplay.study.runner import run_study

    root = tmp_path_factory.getbasetemp()
    if os.environ.get("PYTEST_XDIST_WORKER"):  # each worker's folder is under the run's
        root = root.parent
    folder = root / "shared-runs" / hashlib.sha256(toml.encode()).hexdigest()[:16]
    folder.mkdir(parents=True, exist_ok=True)
    with open(folder / "lock", "a") as lock:
        fcntl.flock(lock.fileno(), fcntl.LOCK_EX)  # released when the file is closed
        if not (folder / "done").exists():
            (folder / "tiny.toml").write_text(toml)
            shutil.rmtree(folder / "run", ignore_errors=True)  # left by a failed attempt
            run_study(load_study_config("quick", folder / "tiny.toml"), folder / "run",
                      show_progress=False)
            (folder / "done").touch()
    return folder / "run"
