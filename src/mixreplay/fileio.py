"""Atomic file writes, and the project's one JSON and CSV writer and reader.

Every result, checkpoint, manifest and metadata file of the project is written
through here (a temporary file in the target's folder, then os.replace), so a kill
at any instant leaves either the old file or the new one.
Also the checks made before long work: can the output folder be written, is there
disk and memory enough, and one-line messages for OS errors.
"""

from __future__ import annotations

import contextlib
import csv
import errno
import fcntl
import io
import json
import math
import os
import shutil
import stat
import tempfile
import weakref
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from mixreplay.errors import MixreplayError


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
    except OSError as e:
        if e.filename is None:  # e.g. a full disk while writing: name the file
            raise OSError(e.errno, e.strerror, str(path)) from e
        raise
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def atomic_write_bytes(path: str | os.PathLike, data: bytes, *, durable: bool = True) -> None:
    """Write `data` to `path` atomically; `durable` also fsyncs it before the rename."""
    with atomic_target(path) as tmp, open(tmp, "wb") as f:  # names `path` on OSError
        f.write(data)
        if durable:
            f.flush()
            os.fsync(f.fileno())


_HELD_LOCKS: weakref.WeakSet[Any] = weakref.WeakSet()
"""The open files holding this process's `hold_lock` locks."""


def hold_lock(path: str | os.PathLike, refusal: str, *, error: type[Exception]) -> Any:
    """Take the exclusive lock of lock file `path` (created if missing) and return the
    open file that holds it; raise `error(refusal)` if another process holds it.

    The lock is `fcntl.flock`: closing the file releases it, and so does the OS when
    the holding process dies, so a killed run leaves no stale lock. The worker
    processes this process starts (`study.backends.pinned_workers.start_process`)
    share the open file: the lock is free only once all of them have ended too.
    """
    fh = open(path, "a")  # noqa: SIM115 (held until the caller closes it)
    try:
        fcntl.flock(fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        fh.close()
        raise error(refusal) from None
    _HELD_LOCKS.add(fh)
    return fh


def adopt_lock(fd: int) -> Any:
    """The open file of lock file descriptor `fd`, inherited from the process that took
    the lock, counted as held by this process too (`held_locks`: passed on to the
    processes it starts). The lock lasts while the caller keeps the file open."""
    fh = open(fd, "a")  # noqa: SIM115 (held until the caller closes it)
    _HELD_LOCKS.add(fh)
    return fh


def held_locks() -> list[Any]:
    """The open files holding the locks this process took with `hold_lock` (and has
    not released by closing them)."""
    return [fh for fh in list(_HELD_LOCKS) if not fh.closed]


@contextlib.contextmanager
def locked(path: str | os.PathLike, refusal: str, *, error: type[Exception]) -> Iterator[None]:
    """`hold_lock` for the duration of a block."""
    fh = hold_lock(path, refusal, error=error)
    try:
        yield
    finally:
        fh.close()


# ----------------------------------------------------------------------------- JSON and CSV


def to_json_safe(obj: Any) -> Any:
    """`obj` as plain JSON types: NumPy scalars/arrays -> Python, tuples/sets -> lists,
    dict keys -> str, and NaN/inf -> None.

    The project's rule for a metric with no value (e.g. mean steps with no success):
    NaN in memory (floats, arrays), null in JSON; `read_json` callers that need arrays
    turn null back into NaN.
    """
    if isinstance(obj, dict):
        return {str(k): to_json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple | set):
        return [to_json_safe(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return to_json_safe(obj.tolist())
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def json_bytes(obj: Any, *, indent: int = 2, sort_keys: bool = True,
               trailing_newline: bool = True) -> bytes:
    """The bytes `write_json` writes for `obj` (see `to_json_safe`)."""
    text = json.dumps(to_json_safe(obj), indent=indent, sort_keys=sort_keys, allow_nan=False)
    return (text + "\n" if trailing_newline else text).encode()


def write_json(path: str | os.PathLike, obj: Any, *, indent: int = 2, sort_keys: bool = True,
               trailing_newline: bool = True, durable: bool = True) -> int:
    """Write `obj` as JSON to `path` atomically (NaN as null); returns the bytes written.

    The defaults are the run folder's format; Minari metadata files pass
    `indent=1, sort_keys=False, trailing_newline=False` (Minari's own layout).
    """
    data = json_bytes(obj, indent=indent, sort_keys=sort_keys,
                      trailing_newline=trailing_newline)
    atomic_write_bytes(path, data, durable=durable)
    return len(data)


class FileFormatError(MixreplayError, ValueError):
    """A file the project reads is missing or not what it should be; names the file."""


def read_json(path: str | os.PathLike, what: str = "JSON file", *,
              error: type[Exception] = FileFormatError) -> Any:
    """The JSON value in `path`; a missing or unreadable file raises `error` naming it."""
    try:
        # O_NONBLOCK: a FIFO put in the file's place opens at once and is refused below
        # (a blocking open would wait forever for a writer).
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK)
    except FileNotFoundError:
        raise error(f"{path}: {what}: file is missing") from None
    except OSError as e:
        raise error(f"{path}: {what}: cannot read ({e.strerror})") from None
    try:
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            raise error(f"{path}: {what}: is not a regular file (a FIFO, device or "
                        "directory)")
        os.set_blocking(fd, True)
        with open(fd, encoding="utf-8", closefd=False) as fh:
            return json.load(fh)
    except OSError as e:
        raise error(f"{path}: {what}: cannot read ({e.strerror})") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise error(f"{path}: {what}: not valid JSON ({e})") from None
    finally:
        os.close(fd)


def write_csv(path: str | os.PathLike, rows: list[dict[str, Any]]) -> None:
    """Write `rows` as CSV atomically (keys of the first row are the header; None and
    NaN as empty cells)."""
    buf = io.StringIO()
    if rows:
        writer = csv.DictWriter(buf, fieldnames=list(rows[0]))
        writer.writeheader()
        for row in rows:
            writer.writerow({k: ("" if v is None else v) for k, v in to_json_safe(row).items()})
    atomic_write_bytes(path, buf.getvalue().encode())


def read_csv(path: str | os.PathLike) -> list[dict[str, str]]:
    """The rows of a CSV file written by `write_csv` (values as strings)."""
    with open(path, newline="", encoding="utf-8") as fh:
        return list(csv.DictReader(fh))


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
