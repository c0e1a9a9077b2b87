"""What made a run folder: the code (package version, a digest of every source file,
the git commit where the package runs from a checkout), the numeric libraries' versions
and the machine.

`run_study` records `current()` in study.json. Run again on a folder made by other
code or libraries, it names what changed (`changes`) and reuses the folder's results
only on request (`--reuse-changed`): bit-identical results hold for the same source,
library versions and CPU model (XLA compiles for the CPU it runs on).
"""

from __future__ import annotations

import hashlib
import os
import platform
import subprocess
from pathlib import Path
from typing import Any

VERSIONED = ("jax", "jaxlib", "numpy", "flax", "optax")
"""Libraries whose versions can change the numbers."""


def source_files() -> dict[str, str]:
    """sha256 of every .py file of the mixreplay package, by path relative to it."""
    import mixreplay

    root = Path(mixreplay.__file__).resolve().parent
    return {path.relative_to(root).as_posix(): hashlib.sha256(path.read_bytes()).hexdigest()
            for path in sorted(root.rglob("*.py"))}


def source_digest(files: dict[str, str]) -> str:
    """One sha256 over the per-file digests (path and digest, sorted by path)."""
    text = "".join(f"{path}:{digest}\n" for path, digest in sorted(files.items()))
    return hashlib.sha256(text.encode()).hexdigest()


def git_commit() -> str | None:
    """The git commit of the checkout the package runs from, with ' (modified)' when the
    package's files differ from it; None where the package is not a tracked part of a git
    checkout (an installed wheel, a copy) or git is not there."""
    import mixreplay

    root = Path(mixreplay.__file__).resolve().parent

    def git(*args: str) -> str | None:
        try:
            done = subprocess.run(["git", "-C", str(root), *args], capture_output=True,
                                  text=True, timeout=10, check=False)
        except (OSError, subprocess.SubprocessError):
            return None
        return done.stdout.strip() if done.returncode == 0 else None

    # A wheel installed into a venv inside some checkout is not that checkout's code:
    # the package's own __init__.py must be a tracked file.
    if git("ls-files", "--error-unmatch", "__init__.py") is None:
        return None
    commit = git("rev-parse", "HEAD")
    if not commit:
        return None
    modified = git("status", "--porcelain", "--untracked-files=no", "--", ".")
    return commit + (" (modified)" if modified else "")


def cpu_model() -> str:
    """The CPU model name (from /proc/cpuinfo on Linux, else `platform.processor()`)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or "unknown"


def versions() -> dict[str, str]:
    """Python's and the VERSIONED libraries' versions ('missing' if not installed)."""
    from importlib.metadata import PackageNotFoundError, version

    out = {"python": platform.python_version()}
    for name in VERSIONED:
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            out[name] = "missing"
    return out


def current() -> dict[str, Any]:
    """The provenance of this process: package version, git commit, source digest and
    files, library versions, machine."""
    from mixreplay.study.run_folder import package_version

    files = source_files()
    return {
        "package_version": package_version(),
        "commit": git_commit(),
        "source_digest": source_digest(files),
        "source_files": files,
        "versions": versions(),
        "machine": {"cpu_model": cpu_model(), "cpu_count": os.cpu_count(),
                    "platform": platform.platform()},
    }


def changes(old: dict[str, Any] | None, new: dict[str, Any]) -> list[str]:
    """What differs between two provenance records, in words (empty: nothing that can
    change results; the commit, core count and platform string are recorded, not
    compared: the source digest decides whether the code is the same)."""
    if not old:
        return ["the folder records no provenance (made by an older mixreplay)"]
    out = []
    if old.get("package_version") != new["package_version"]:
        out.append(f"package version {old.get('package_version')} -> "
                   f"{new['package_version']}")
    if old.get("source_digest") != new["source_digest"]:
        a, b = old.get("source_files", {}), new["source_files"]
        changed = sorted(p for p in set(a) & set(b) if a[p] != b[p])
        parts = []
        if changed:
            parts.append("changed " + ", ".join(changed))
        if sorted(set(b) - set(a)):
            parts.append("added " + ", ".join(sorted(set(b) - set(a))))
        if sorted(set(a) - set(b)):
            parts.append("removed " + ", ".join(sorted(set(a) - set(b))))
        out.append("source files: " + ("; ".join(parts) or "digest differs"))
    old_v, new_v = old.get("versions", {}), new["versions"]
    for name in sorted(set(old_v) | set(new_v)):
        if old_v.get(name) != new_v.get(name):
            out.append(f"{name} {old_v.get(name)} -> {new_v.get(name)}")
    old_cpu = old.get("machine", {}).get("cpu_model")
    if old_cpu != new["machine"]["cpu_model"]:
        out.append(f"CPU model {old_cpu!r} -> {new['machine']['cpu_model']!r}")
    return out
