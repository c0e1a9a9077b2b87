"""study.provenance: the git commit recorded beside the source digest."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import mixreplay

PACKAGE = Path(mixreplay.__file__).resolve().parent


def _commit_seen_by(root: Path) -> str:
    """git_commit() as a fresh interpreter reports it for the package copy under root."""
    env = {**os.environ, "PYTHONPATH": str(root)}
    code = ("import mixreplay, sys; from mixreplay.study.provenance import git_commit; "
            "assert mixreplay.__file__.startswith(sys.argv[1]), mixreplay.__file__; "
            "print(git_commit())")
    done = subprocess.run([sys.executable, "-c", code, str(root)], env=env,
                          capture_output=True, text=True, timeout=120, check=True)
    return done.stdout.strip()


def _git(repo: Path, *args: str) -> str:
    return subprocess.run(["git", "-C", str(repo), "-c", "user.name=t", "-c",
                           "user.email=t@example.org", *args], capture_output=True,
                          text=True, check=True).stdout.strip()


def test_commit_of_a_checkout_clean_modified_and_outside_git(tmp_path):
    repo = tmp_path / "repo"
    shutil.copytree(PACKAGE, repo / "src" / "mixreplay",
                    ignore=shutil.ignore_patterns("__pycache__"))
    _git(repo, "init", "-q")
    _git(repo, "add", ".")
    _git(repo, "commit", "-q", "-m", "package")
    head = _git(repo, "rev-parse", "HEAD")
    assert _commit_seen_by(repo / "src") == head

    (repo / "src" / "mixreplay" / "errors.py").write_text(
        (repo / "src" / "mixreplay" / "errors.py").read_text() + "\n# changed\n")
    assert _commit_seen_by(repo / "src") == f"{head} (modified)"

    # Untracked inside a checkout (a venv's site-packages under a repo): not its code.
    inside = repo / "venv-site"
    shutil.copytree(PACKAGE, inside / "mixreplay", ignore=shutil.ignore_patterns("__pycache__"))
    assert _commit_seen_by(inside) == "None"

    outside = tmp_path / "copy"
    shutil.copytree(PACKAGE, outside / "mixreplay", ignore=shutil.ignore_patterns("__pycache__"))
    assert _commit_seen_by(outside) == "None"


def test_commit_is_recorded_and_not_compared():
    from mixreplay.study import provenance

    now = provenance.current()
    assert "commit" in now
    other = {**now, "commit": "0" * 40}
    assert provenance.changes(other, now) == []
