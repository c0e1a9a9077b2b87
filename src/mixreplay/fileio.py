"""Atomic file writes: a temporary file in the target's folder, then os.replace.

Every result, checkpoint, manifest and metadata file of the project is written
through here, so a kill at any instant leaves either the old file or the new one.
Also the checks made before long work: can the output folder be written, is there
disk and memory enough, and one-line messages for OS errors.
"""

from __future__ import annotations

import contextlib
import errno
import os
import shutil
import stat
import tempfile
from collections.abc import Iterator
from pathlib import Path


def _file_mode() -> int:
    """The mode a plain open() would give a new file (mkstemp makes it 0o600)."""
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


@contextlib.contextmanager
def atomic_target(path: str | os.PathLike) -> Iterator[Path]:
    """A temporary path to write; it replaces `path` if the block ends without error."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        os.chmod(tmp, _file_mode())
        yield Path(tmp)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def atomic_write_bytes(path: str | os.PathLike, data: bytes, *, durable: bool = True) -> None:
    """Write `data` to `path` atomically; `durable` also fsyncs it before the rename."""
    try:
        with atomic_target(path) as tmp, open(tmp, "wb") as f:
            f.write(data)
            if durable:
                f.flush()
                os.fsync(f.fileno())
    except OSError as e:
        if e.filename is not None:
            raise
        # A failed write (disk full, file-size limit) names no file: name the target.
        raise OSError(e.errno, e.strerror, str(path)) from e


def check_dir_writable(path: str | os.PathLike) -> Path:
    """Check, before any work, that files can be created in directory `path`.

    When `path` does not exist yet, its nearest existing ancestor must be a directory in
    which it can be created. Probes with a real temporary file (so a read-only mount or
    a full disk shows, whoever runs it); creates nothing that stays. Raises OSError
    with `filename` set to the path at fault; returns the directory probed.
    """
    path = Path(path)
    at = path
    while True:
        try:
            st = os.stat(at)
        except (FileNotFoundError, NotADirectoryError):
            if at.parent == at:
                raise
            at = at.parent
            continue
        except OSError as e:
            raise OSError(e.errno, e.strerror, str(at)) from None
        if not stat.S_ISDIR(st.st_mode):
            raise NotADirectoryError(errno.ENOTDIR, "exists and is not a directory", str(at))
        break
    try:
        fd, tmp = tempfile.mkstemp(prefix=".write-check-", dir=at)
    except OSError as e:
        what = "cannot create files in it" if at == path else f"cannot create {path} in it"
        raise OSError(e.errno, f"{e.strerror}: {what}", str(at)) from None
    os.close(fd)
    os.unlink(tmp)
    return at


def os_error_line(e: OSError) -> str:
    """One line for an OSError: the path(s) it is about and the system's reason."""
    reason = e.strerror or str(e)
    if e.filename is None:
        return reason
    if getattr(e, "filename2", None) is not None:
        return f"{e.filename} -> {e.filename2}: {reason}"
    return f"{e.filename}: {reason}"


DATASET_BYTES_PER_TRANSITION = 600
"""A low estimate of the disk one stored transition takes (arrow episodes of ~10 steps
measured ~760 bytes each, metadata included), so only what surely cannot fit is refused."""


def disk_problem(directory: str | os.PathLike, transitions: int) -> str | None:
    """Why `transitions` more dataset transitions cannot fit on `directory`'s disk, or None."""
    try:
        free = shutil.disk_usage(directory).free
    except OSError:
        return None  # unknown: let the write itself report
    need = transitions * DATASET_BYTES_PER_TRANSITION
    if need <= free:
        return None
    return (f"needs at least {need / 1e9:.1f} GB of disk ({DATASET_BYTES_PER_TRANSITION} bytes "
            f"per transition), {free / 1e9:.1f} GB is free at {directory} (at most about "
            f"{free // DATASET_BYTES_PER_TRANSITION} transitions fit)")


def available_memory() -> int | None:
    """Bytes of memory available now (Linux MemAvailable), None when unknown."""
    try:
        with open("/proc/meminfo", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def memory_problem(need: int) -> str | None:
    """Why `need` bytes cannot be held in memory now, or None (also when unknown)."""
    have = available_memory()
    if have is None or need <= have:
        return None
    return f"needs about {need / 1e9:.1f} GB of memory, {have / 1e9:.1f} GB is available"
