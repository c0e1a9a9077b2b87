"""Ctrl-C (a real SIGINT) ends `mixreplay explore` cleanly with status 130, every time,
and the rerun resumes; a killed study driver leaves no worker running."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import time

from _cli import interruptible_cli


def test_sigint_during_explore_exits_130_every_time(tmp_path):
    work, data = tmp_path / "work", tmp_path / "data"
    cmd = interruptible_cli("explore", "--transitions", "1000000", "--out", str(work),
                            "--data-dir", str(data), "--eval-layouts", "3", "--hidden", "16,16",
                            "--batch-size", "16", "--checkpoint-every", "2")
    env = {**os.environ, "MIXREPLAY_PROGRESS": "1"}  # the live progress display on, too
    chunks = 0
    for attempt in range(3):
        proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                text=True)
        progress = work / "progress.json"
        deadline = time.time() + 300
        # Interrupt once this run has committed a chunk of its own (mid-training).
        while time.time() < deadline and proc.poll() is None:
            if _chunks(progress) > chunks:  # chunks are quick: poll for "more", not "one more"
                break
            time.sleep(0.05)
        assert proc.poll() is None, proc.communicate()[1][-2000:]
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=120)
        assert proc.returncode == 130, (attempt, proc.returncode, err[-2000:])
        assert "interrupted; finished work is saved" in err
        assert "Traceback" not in err, err[-2000:]
        chunks = _chunks(progress)
    assert chunks >= 3  # every rerun resumed and went on


def _chunks(progress) -> int:
    """Chunks committed so far according to explore's progress.json (0 before the first)."""
    try:
        return int(json.loads(progress.read_text())["chunks"])
    except (FileNotFoundError, ValueError, KeyError):  # not there yet, or being replaced
        return 0


ORPHAN_STUDY = """
ratios = [0.0, 1.0]
seeds = 2
episodes = 400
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


def _descendants(pid: int) -> set[int]:
    """Every live process below `pid` (by /proc's parent ids)."""
    children: dict[int, list[int]] = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                stat = open(f"/proc/{entry}/stat").read()
            except OSError:
                continue
            ppid = int(stat.rsplit(")", 1)[1].split()[1])
            children.setdefault(ppid, []).append(int(entry))
    found, todo = set(), [pid]
    while todo:
        for child in children.get(todo.pop(), []):
            found.add(child)
            todo.append(child)
    return found


def _cmdline(pid: int) -> str:
    try:
        return open(f"/proc/{pid}/cmdline").read().replace("\0", " ")
    except OSError:
        return ""


def _alive(pid: int) -> bool:
    """True while `pid` runs (a zombie, dead but not yet reaped, does not)."""
    try:
        stat = open(f"/proc/{pid}/stat").read()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


def _lock_free(path) -> bool:
    import fcntl

    with open(path, "a") as fh:
        try:
            fcntl.flock(fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            return False
        fcntl.flock(fh.fileno(), fcntl.LOCK_UN)
        return True


def test_killed_driver_takes_its_workers_and_holds_the_lock_until_they_end(tmp_path):
    """kill -9 of the study's driver during cells: its workers stop at once, and the run
    folder's lock stays taken while any of them still runs (a rerun cannot run beside
    them)."""
    import sys

    import numpy as np

    from mixreplay.data.datasets import write_transitions
    from mixreplay.data.transition import SOURCE_DEMO, SOURCE_SELF, Transition
    from mixreplay.env.core import EnvParams

    data = tmp_path / "data"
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
    toml = tmp_path / "study.toml"
    toml.write_text(ORPHAN_STUDY)
    run = tmp_path / "run"
    proc = subprocess.Popen(
        [sys.executable, "-m", "mixreplay.study.cli", "--preset", "quick", "--config",
         str(toml), "--out", str(run), "--data-dir", str(data), "--demos", "test/demos-v0",
         "--exploration", "test/explo-v0", "--no-report"],
        env={**os.environ, "MIXREPLAY_PROGRESS": "0"}, start_new_session=True,
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    workers: set[int] = set()
    try:
        deadline = time.time() + 300
        # Both workers mid-cell: each has committed a chunk.
        while proc.poll() is None and time.time() < deadline and not all(
                any((run / "cells" / c / "chunks").glob("ep*.json"))
                for c in ("p0.0000_s0", "p0.0000_s1")):
            time.sleep(0.02)
        assert proc.poll() is None, proc.stderr.read().decode()[-2000:]
        workers = {p for p in _descendants(proc.pid) if "spawn_main" in _cmdline(p)}
        assert len(workers) >= 2  # (multiprocessing's resource tracker is not one)
        os.kill(proc.pid, signal.SIGKILL)  # the driver only
        proc.wait()
        killed = time.time()
        while time.time() < killed + 10:
            if _lock_free(run / ".lock"):
                # Free only once every worker has ended.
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
