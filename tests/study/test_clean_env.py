"""Results do not depend on the caller's shell: a study run from an empty environment
(no XLA_FLAGS, no thread limits) gives byte-identical cells on the local backend and
on a local Ray instance. The networks and batches are large enough
for XLA's CPU compiler to split work when a process may use several cores: a Ray task
not pinned to one core, as local workers are, then trains to other numbers."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from _require import require_import

require_import("ray", "needs Ray: pip install -e '.[ray]' (make does it)")
# pytest-xdist: with the other Ray tests in one work unit (one Ray instance at a time)
pytestmark = pytest.mark.xdist_group("ray")

TINY = """
ratios = [0.5]
seeds = 1
episodes = 4
checkpoint_every = 2
exploration_transitions = 300
demo_transitions = 300
buffer_size = 300
eval_layouts = 3
batch_size = 512
updates_per_episode = 2
workers = 1
[learner]
hidden = [256, 256]
"""


def _clean_env(tmp: Path) -> dict[str, str]:
    """What `env -i PATH=... HOME=...` leaves (plus a private Ray temp folder)."""
    return {"PATH": os.environ.get("PATH", "/usr/bin:/bin"), "HOME": str(tmp),
            "RAY_USAGE_STATS_ENABLED": "0", "MIXREPLAY_RAY_NODE_IP": "127.0.0.1",
            "RAY_ADDRESS": "local",  # never another run's cluster on this machine
            **{k: os.environ[k] for k in ("PYTHONPATH",) if k in os.environ}}


def _study(config: Path, out: Path, env: dict[str, str], *extra: str) -> None:
    cmd = [sys.executable, "-m", "mixreplay.cli", "study", "--preset", "quick", "--config",
           str(config), "--out", str(out), "--no-report", *extra]
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]


def test_local_and_ray_agree_from_an_empty_environment(tmp_path):
    config = tmp_path / "tiny.toml"
    config.write_text(TINY)
    env = _clean_env(tmp_path)
    _study(config, tmp_path / "local", env)
    _study(config, tmp_path / "ray", env, "--backend", "ray")
    for run in ("local", "ray"):
        assert len(list((tmp_path / run / "cells").glob("*/result.json"))) == 1, run
    for name in ("mixed/p0.5000.safetensors", "cells/p0.5000_s0/result.json",
                 "cells/p0.5000_s0/training.csv"):
        local, ray = ((tmp_path / run / name).read_bytes() for run in ("local", "ray"))
        assert local == ray, name
    for stage in ("exploration", "demos"):  # the datasets the driver made, by content
        digests = [json.loads((tmp_path / run / "stages" / f"{stage}.json").read_text())["digest"]
                   for run in ("local", "ray")]
        assert digests[0] == digests[1], stage
