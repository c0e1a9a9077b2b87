"""The project as a user installs it: a wheel built from the sources, installed (not
editable) into a fresh virtual environment, run from there.

The new environment sees the dependencies of the one running the tests (a `.pth` file
naming its site-packages) but imports mixreplay only from the wheel: the checks then
find every file the package needs at run time that pyproject.toml forgot to ship (the
web page, its static files, the database migrations, the study's parts)."""

from __future__ import annotations

import os
import shutil
import socket
import sqlite3
import subprocess
import sys
import sysconfig
import time
import urllib.request
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

TINY_STUDY = """
ratios = [0.0, 1.0]
seeds = 1
episodes = 2
checkpoint_every = 2
exploration_transitions = 100
demo_transitions = 100
buffer_size = 100
eval_layouts = 2
batch_size = 16
updates_per_episode = 1
workers = 1
[learner]
hidden = [8, 8]
"""


@dataclass(frozen=True)
class Installed:
    """A virtual environment holding the wheel, and a scratch folder to run in."""

    venv: Path
    work: Path
    env: dict[str, str]

    @property
    def python(self) -> Path:
        return self.venv / "bin" / "python"

    @property
    def mixreplay(self) -> Path:
        return self.venv / "bin" / "mixreplay"

    def run(self, *args: str | Path, timeout: float = 120) -> subprocess.CompletedProcess:
        return subprocess.run([str(a) for a in args], cwd=self.work, env=self.env,
                              capture_output=True, text=True, timeout=timeout)


def _site_packages(venv: Path) -> Path:
    return Path(sysconfig.get_path("purelib", vars={"base": str(venv), "platbase": str(venv)}))


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> Installed:
    base = tmp_path_factory.mktemp("wheel")
    # Build from a copy of what the sdist would hold, so the checkout gets no build files.
    src = base / "src-copy"
    shutil.copytree(ROOT / "src", src / "src",
                    ignore=shutil.ignore_patterns("__pycache__", "*.egg-info"))
    for name in ("pyproject.toml", "README.md", "LICENSE"):
        shutil.copy2(ROOT / name, src / name)
    dist = base / "dist"
    build = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q",
                            "-w", str(dist), str(src)], capture_output=True, text=True,
                           timeout=300)
    assert build.returncode == 0, build.stderr[-3000:]
    (wheel,) = dist.glob("mixreplay-*.whl")

    venv = base / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--system-site-packages", "--without-pip",
                    str(venv)], check=True, timeout=120)
    site = _site_packages(venv)
    deps = {sysconfig.get_path("purelib"), sysconfig.get_path("platlib")}
    # Only the directories themselves: the .pth files inside them (the checkout's editable
    # install among them) are not processed, so mixreplay is not importable through them.
    (site / "project-deps.pth").write_text("".join(f"{d}\n" for d in sorted(deps)))
    install = subprocess.run([sys.executable, "-m", "pip", "--python", str(venv / "bin" / "python"),
                              "install", "--no-deps", "--no-index", "-q", str(wheel)],
                             capture_output=True, text=True, timeout=300)
    assert install.returncode == 0, install.stderr[-3000:]

    work = base / "work"
    work.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME")}
    env["MIXREPLAY_DATA_DIR"] = str(work / "data")
    return Installed(venv, work, env)


def test_mixreplay_comes_from_the_wheel(installed):
    out = installed.run(installed.python, "-c",
                        "import mixreplay, mixreplay.cli; print(mixreplay.__file__)")
    assert out.returncode == 0, out.stderr
    where = Path(out.stdout.strip()).resolve()
    assert where.is_relative_to(_site_packages(installed.venv).resolve()), where
    assert not where.is_relative_to(ROOT)
    dist = list(_site_packages(installed.venv).glob("mixreplay-*.dist-info"))
    assert len(dist) == 1 and "License-Expression: MIT" in (dist[0] / "METADATA").read_text()
    assert (dist[0] / "licenses" / "LICENSE").is_file()
    assert not (dist[0] / "direct_url.json").exists() or '"editable": true' not in (
        dist[0] / "direct_url.json").read_text()


def test_help_lists_every_subcommand(installed):
    out = installed.run(installed.mixreplay, "--help")
    assert out.returncode == 0, out.stderr
    for command in ("rollout", "record", "serve", "export-demos", "demos", "explore",
                    "study", "report"):
        assert command in out.stdout


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _get(url: str) -> tuple[int, bytes]:
    with urllib.request.urlopen(url, timeout=5) as r:
        return r.status, r.read()


def test_serve_finds_its_page_static_files_and_migrations(installed):
    port = _free_port()
    db = installed.work / "demos.sqlite"
    proc = subprocess.Popen([str(installed.mixreplay), "serve", "--db", f"sqlite:///{db}",
                             "--port", str(port)], cwd=installed.work, env=installed.env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    url = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 90
        while True:
            assert proc.poll() is None, proc.stdout.read()
            try:
                if _get(url + "/api/config")[0] == 200:
                    break
            except OSError:
                pass
            assert time.monotonic() < deadline, "mixreplay serve did not answer within 90 s"
            time.sleep(0.2)
        status, page = _get(url + "/")
        assert status == 200 and b"<html" in page.lower()
        for name in ("app.js", "sim.js", "style.css"):
            status, body = _get(f"{url}/static/{name}")
            assert status == 200 and body == (ROOT / "src/mixreplay/demos/web/static" / name
                                               ).read_bytes()
    finally:
        proc.terminate()
        try:
            proc.wait(20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    with sqlite3.connect(db) as conn:  # the Alembic migrations ran from the installed files
        tables = {r[0] for r in conn.execute("SELECT name FROM sqlite_master WHERE type='table'")}
        (revision,) = conn.execute("SELECT version_num FROM alembic_version").fetchone()
    assert {"alembic_version", "episodes"} <= tables and revision


def test_quick_study_runs(installed):
    toml = installed.work / "tiny.toml"
    toml.write_text(TINY_STUDY)
    run = installed.work / "run"
    out = installed.run(installed.mixreplay, "study", "--preset", "quick", "--config", toml,
                        "--out", run, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    cells = sorted(p.parent.name for p in run.glob("cells/*/result.json"))
    assert cells == ["p0.0000_s0", "p1.0000_s0"]
    assert (run / "study.json").is_file() and (run / "report" / "report.md").is_file()
    written = {p.name for p in installed.work.iterdir() if not p.name.startswith("demos.sqlite")}
    assert written == {"run", "tiny.toml"}  # the run folder holds everything the study made
