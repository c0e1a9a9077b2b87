"""A study's worker processes, seen from outside: a driver killed by SIGKILL during the
cells takes its workers with it (and its run folder's lock stays taken until they have
ended); a full disk in a worker ends the study with one line naming the file."""

from __future__ import annotations

import contextlib
import fcntl
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from mixreplay.data.transition import SOURCE_DEMO, SOURCE_SELF, Transition
from mixreplay.env.core import EnvParams
from mixreplay.tasks.obstacle_nav.datasets import write_transitions

STUDY = """
ratios = [0.0, 1.0]
seeds = 2
episodes = {episodes}
checkpoint_every = 2
buffer_size = 200
demo_transitions = 200
exploration_transitions = 200
eval_layouts = 2
batch_size = 16
updates_per_episode = 2
workers = 2
[learner]
hidden = [16, 16]
"""


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory) -> Path:
    """Demonstrations and self-exploration of 200 transitions each (so a study goes
    straight to its cells)."""
    data = tmp_path_factory.mktemp("data")
    for name, flag, source in (("demos", SOURCE_DEMO, "scripted"),
                               ("explo", SOURCE_SELF, "self-exploration")):
        rng = np.random.default_rng(flag)
        n, dim = 200, EnvParams().obs_dim
        write_transitions(f"test/{name}-v0", Transition(
            obs=rng.normal(size=(n, dim)).astype(np.float32),
            action=rng.dirichlet(np.ones(5), size=n).astype(np.float32),
            reward=-rng.uniform(size=n).astype(np.float32),
            next_obs=rng.normal(size=(n, dim)).astype(np.float32),
            terminated=np.zeros(n, bool), truncated=(np.arange(n) % 25) == 24,
            source=np.full(n, flag, np.int8)), source=source, data_dir=data)
    return data


def _start_study(tmp_path: Path, data: Path, episodes: int, env: dict[str, str] | None = None
                 ) -> tuple[subprocess.Popen, Path]:
    toml = tmp_path / "study.toml"
    toml.write_text(STUDY.format(episodes=episodes))
    run = tmp_path / "run"
    proc = subprocess.Popen(
        [sys.executable, "-m", "mixreplay.cli", "study", "--preset", "quick", "--config",
         str(toml), "--out", str(run), "--data-dir", str(data), "--demos", "test/demos-v0",
         "--exploration", "test/explo-v0", "--no-report"],
        env={**os.environ, "MIXREPLAY_PROGRESS": "0", **(env or {})}, start_new_session=True,
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    return proc, run


def _proc_file(pid: int, name: str) -> str:
    try:
        with open(f"/proc/{pid}/{name}") as fh:
            return fh.read()
    except OSError:
        return ""


def _descendants(pid: int) -> set[int]:
    """Every live process below `pid` (by /proc's parent ids)."""
    children: dict[int, list[int]] = {}
    for entry in os.listdir("/proc"):
        stat = _proc_file(int(entry), "stat") if entry.isdigit() else ""
        if stat:
            children.setdefault(int(stat.rsplit(")", 1)[1].split()[1]), []).append(int(entry))
    found, todo = set(), [pid]
    while todo:
        for child in children.get(todo.pop(), []):
            found.add(child)
            todo.append(child)
    return found


def _alive(pid: int) -> bool:
    """True while `pid` runs (a zombie, dead but not yet reaped, does not)."""
    stat = _proc_file(pid, "stat")
    return bool(stat) and stat.rsplit(")", 1)[1].split()[0] != "Z"


def _lock_free(path: Path) -> bool:
    with open(path, "a") as fh:
        try:
            fcntl.flock(fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            return False
        fcntl.flock(fh.fileno(), fcntl.LOCK_UN)
        return True


def test_killed_driver_takes_its_workers_and_holds_the_lock_until_they_end(tmp_path, data_dir):
    proc, run = _start_study(tmp_path, data_dir, episodes=400)
    workers: set[int] = set()
    try:
        deadline = time.time() + 300
        # Both workers mid-cell: each has committed a chunk.
        while proc.poll() is None and time.time() < deadline and not all(
                any((run / "cells" / c / "chunks").glob("ep*.json"))
                for c in ("p0.0000_s0", "p0.0000_s1")):
            time.sleep(0.02)
        assert proc.poll() is None, proc.stderr.read()[-2000:]
        workers = {p for p in _descendants(proc.pid)
                   if "spawn_main" in _proc_file(p, "cmdline")}
        assert len(workers) >= 2  # (multiprocessing's resource tracker is not one)
        os.kill(proc.pid, signal.SIGKILL)  # the driver only
        proc.wait()
        killed = time.time()
        while time.time() < killed + 10:
            if _lock_free(run / ".lock"):
                # A second study could take the folder now: no worker may be left.
                assert not [p for p in workers if _alive(p)]
                break
            time.sleep(0.01)
        assert _lock_free(run / ".lock")
        assert not [p for p in workers if _alive(p)]
        assert time.time() - killed < 5
    finally:
        for pid in workers | _descendants(proc.pid) | {proc.pid}:
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)


FULL_DISK = """
import builtins, multiprocessing, os

_open = builtins.open
_under = os.environ["MIXREPLAY_TEST_FULL_DISK_UNDER"]


def _open_on_a_full_disk(file, mode="r", *args, **kwargs):
    # In worker processes (spawned by multiprocessing), files written under the folder
    # are /dev/full: their writes fail with the kernel's ENOSPC, as on a full disk.
    if (multiprocessing.parent_process() is not None and isinstance(file, (str, os.PathLike))
            and os.fspath(file).startswith(_under) and any(c in mode for c in "wax+")):
        return _open("/dev/full", mode.replace("x", "w"), *args, **kwargs)
    return _open(file, mode, *args, **kwargs)


builtins.open = _open_on_a_full_disk
"""


def test_full_disk_in_a_worker_is_one_line_naming_the_file(tmp_path, data_dir):
    site = tmp_path / "site"
    site.mkdir()
    (site / "sitecustomize.py").write_text(FULL_DISK)
    run = tmp_path / "run"
    path = os.pathsep.join(p for p in (str(site), os.environ.get("PYTHONPATH")) if p)
    proc, run = _start_study(tmp_path, data_dir, episodes=4, env={
        "PYTHONPATH": path, "MIXREPLAY_TEST_FULL_DISK_UNDER": str(run / "cells")})
    try:
        _, err = proc.communicate(timeout=300)
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 1, err[-3000:]
    lines = err.strip().splitlines()
    assert "Traceback" not in err and "CellJob" not in err, err[-3000:]
    assert [line for line in lines if "error" in line.lower()] == lines[-1:], err[-3000:]
    assert lines[-1].startswith(f"mixreplay study: error: {run / 'cells'}"), lines[-1]
    assert lines[-1].endswith(": No space left on device"), lines[-1]
