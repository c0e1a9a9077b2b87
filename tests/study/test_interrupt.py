"""Ctrl-C (a real SIGINT) ends `mixreplay explore` cleanly with status 130, every time,
and the rerun resumes (no crash at interpreter shutdown, however often it is tried)."""

from __future__ import annotations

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
