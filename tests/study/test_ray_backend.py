"""The study on a real Ray cluster: a head and a second worker node on loopback.

The cluster is started with `ray start` (two nodes, one CPU each, dashboard off, on
127.0.0.2 and 127.0.0.3: Ray swaps 127.0.0.1 for the machine's interface address,
other loopback addresses it keeps). The same tiny study runs on the local backend
and through `--address`; results must match cell by cell, checkpoints included.
"""

from __future__ import annotations

import json
import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import pytest
from _require import require_import
from _tiny import STUDY, shared_run

ray = require_import("ray", "needs Ray: pip install -e '.[ray]' (make does it)")
# pytest-xdist: one work unit with test_clean_env.py (its Ray instance would meet this
# cluster's, and `ray stop --force` ends every Ray process of the machine)
pytestmark = pytest.mark.xdist_group("ray")

from mixreplay.cli import main  # noqa: E402
from mixreplay.study import runner  # noqa: E402
from mixreplay.study.backends.ray_cluster import RayBackend  # noqa: E402
from mixreplay.study.config import load_study_config  # noqa: E402

HEAD_IP, WORKER_IP = "127.0.0.2", "127.0.0.3"
RAY_BIN = Path(sys.executable).with_name("ray")

# test_study.py's tiny study (`_tiny.STUDY`; the local reference is its run folder, made
# once per pytest run), on as many workers as the machine gives
TINY = {k: v for k, v in tomllib.loads(STUDY).items() if k not in ("workers", "learner")}
LEARNER = tomllib.loads(STUDY)["learner"]


def _free_port(host: str) -> int:
    with socket.socket() as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def _ray(args: list[str], env: dict[str, str]) -> None:
    subprocess.run([str(RAY_BIN), *args], env=env, check=True, capture_output=True, timeout=120)


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    """Address of a two-node Ray cluster on loopback, with its own auth token."""
    tmp = tmp_path_factory.mktemp("ray")
    token = tmp / "token"
    token.write_text(secrets.token_hex(32))
    env = {**os.environ, "RAY_AUTH_TOKEN_PATH": str(token), "RAY_USAGE_STATS_ENABLED": "0"}
    port = _free_port(HEAD_IP)
    address = f"{HEAD_IP}:{port}"
    common = ["--num-cpus=1", "--disable-usage-stats"]
    _ray(["start", "--head", f"--node-ip-address={HEAD_IP}", f"--port={port}",
          "--include-dashboard=false", *common], env)
    try:
        _ray(["start", f"--address={address}", f"--node-ip-address={WORKER_IP}", *common], env)
        old = {k: os.environ.get(k) for k in ("RAY_AUTH_TOKEN_PATH", "RAY_USAGE_STATS_ENABLED")}
        os.environ.update({k: env[k] for k in old})
        yield {"address": address, "env": env}
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    finally:
        subprocess.run([str(RAY_BIN), "stop", "--force"], env=env, capture_output=True,
                       timeout=120)


def _write_config(path: Path) -> Path:
    lines = []
    for k, v in TINY.items():
        lines.append(f"{k} = {json.dumps(v)}")
    lines.append("[learner]")
    lines += [f"{k} = {json.dumps(v)}" for k, v in LEARNER.items()]
    path.write_text("\n".join(lines) + "\n")
    return path


def _cell_results(out: Path) -> dict[str, dict]:
    return {
        p.parent.name: json.loads(p.read_text())
        for p in sorted((out / "cells").glob("*/result.json"))
    }


def _study_cmd(config: Path, out: Path, *extra: str) -> list[str]:
    return [sys.executable, "-m", "mixreplay.cli", "study", "--preset", "quick",
            "--config", str(config), "--out", str(out), "--no-report", *extra]


@pytest.fixture(scope="module")
def local_run(tmp_path_factory):
    """The tiny study on the local backend (the reference; read only): test_study.py's."""
    return shared_run(tmp_path_factory, STUDY)


def test_ray_cluster_matches_local_and_resumes_after_driver_kill(cluster, local_run, tmp_path):
    config = _write_config(tmp_path / "tiny.toml")
    out = tmp_path / "run"
    cmd = _study_cmd(config, out, "--backend", "ray", "--address", cluster["address"])
    env = {**cluster["env"], "PYTHONUNBUFFERED": "1"}

    # Kill the driver as soon as its first cell has landed on disk.
    driver = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.time() + 300
    while time.time() < deadline and driver.poll() is None:
        if list((out / "cells").glob("*/result.json")):
            break
        time.sleep(0.2)
    assert driver.poll() is None, driver.stderr.read().decode()[-3000:]
    driver.send_signal(signal.SIGKILL)
    driver.wait()
    first = _cell_results(out)
    assert 1 <= len(first) < 4
    stamps = {name: (out / "cells" / name / "result.json").stat().st_mtime_ns for name in first}

    done = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    results = _cell_results(out)
    reference = _cell_results(local_run)
    assert sorted(results) == sorted(reference) == sorted(
        ["p0.0000_s0", "p0.0000_s1", "p1.0000_s0", "p1.0000_s1"]
    )
    for name in first:  # cells saved before the kill were skipped, not recomputed
        assert (out / "cells" / name / "result.json").stat().st_mtime_ns == stamps[name]
    for name, ref in reference.items():
        assert results[name] == ref, name
    # Same layout on disk: every file the local backend wrote, the Ray run wrote too.
    for cell in (local_run / "cells").iterdir():
        local_files = {p.relative_to(cell) for p in cell.rglob("*") if p.is_file()} - {
            Path("timing.json")}
        ray_files = {p.relative_to(out / "cells" / cell.name)
                     for p in (out / "cells" / cell.name).rglob("*") if p.is_file()}
        assert local_files <= ray_files, cell.name

    # The report reads a Ray run folder like a local one (`mixreplay report`, in this process).
    assert main(["report", str(out)]) == 0
    assert (out / "report" / "report.md").exists()


class _KillingBackend(RayBackend):
    """Kills the worker of the first cell once it has saved its first checkpoint."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.killed: list[int] = []

    def map(self, fn, jobs, on_message=None, *, data=None):
        def spy(index, msg):
            if not self.killed and msg.get("phase") == "train" and \
                    msg["episode"] >= TINY["checkpoint_every"]:
                self.killed.append(msg["worker_pid"])
                os.kill(msg["worker_pid"], signal.SIGKILL)
            if on_message is not None:
                on_message(index, msg)

        return super().map(fn, jobs, spy, data=data)


def test_worker_killed_mid_cell_is_retried(cluster, local_run, tmp_path, monkeypatch):
    out = tmp_path / "run"
    out.mkdir()
    # Reuse the reference run's stages (datasets, mixed buffers, layouts): cells only.
    for name in ("study.json", "stages", "mixed", "datasets"):
        src = local_run / name
        (shutil.copytree if src.is_dir() else shutil.copy)(src, out / name)
    cfg = load_study_config("quick", _write_config(tmp_path / "tiny.toml"))
    backend = _KillingBackend(cluster["address"])
    monkeypatch.setattr(runner, "make_backend", lambda *a, **k: backend)
    runner.run_study(cfg, out, make_report=False, show_progress=False)
    assert len(backend.killed) == 1
    results = _cell_results(out)
    reference = _cell_results(local_run)
    assert sorted(results) == sorted(reference)
    for name, ref in reference.items():
        assert results[name] == ref, name


def test_ray_backend_bad_address_is_a_clear_error(tmp_path):
    port = _free_port(HEAD_IP)
    backend = RayBackend(f"{HEAD_IP}:{port}")
    with pytest.raises(runner.StudyError, match="--address"):
        backend._init()


def test_without_ray_the_backend_says_how_to_install_it():
    code = (
        "import sys; sys.modules['ray'] = None\n"  # as if Ray were not installed
        "from mixreplay.study.backends import make_backend\n"
        "from mixreplay.study.run_folder import StudyError\n"
        "try:\n"
        "    make_backend('ray')\n"
        "except StudyError as e:\n"
        "    print(e)\n"
        "    raise SystemExit(3)\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 3, proc.stderr
    assert "pip install 'mixreplay[ray]'" in proc.stdout
