"""The study's sweep on a Ray cluster: one Ray task per (p, seed) cell.

The source datasets and the mixed buffers go into Ray's object store once; each
cell becomes a task with a declared CPU (XLA on one thread in its worker, as in the
local backend), trains in a scratch folder of its worker and returns the cell's
files; the driver writes them into the run folder with the local backend's layout
(`result.json` last), so `mixreplay report` reads either. A worker that dies is
retried by Ray (`max_retries`); a finished cell is on the driver's disk, so a driver
killed and run again skips it. Progress messages stream back through a Ray queue.

Ray is optional (`pip install 'mixreplay[ray]'`); this module imports it lazily.
Ray moves task arguments and results with its own serializer; nothing here reads
files with pickle: datasets and checkpoints keep their own formats.
"""

from __future__ import annotations

import dataclasses
import os
import socket
import tempfile
from pathlib import Path
from typing import Any

from mixreplay.errors import MixreplayError
from mixreplay.fileio import atomic_write_bytes
from mixreplay.study.backends.base import CellFn, OnMessage
from mixreplay.study.backends.pinned_workers import (
    COMPILE_CACHE_VAR,
    _fn_ref,
    _resolve,
    default_compile_cache_dir,
    numerics_env,
    pin_to_one_core,
    set_numerics_env,
)
from mixreplay.study.run_folder import RESULT_FILE, CellData, CellJob, StudyError

RAY_MISSING = (
    "--backend ray needs Ray, which is not installed: pip install 'mixreplay[ray]' "
    "(or pip install 'ray[default]>=2.30'), or run with --backend local"
)

# Environment of a cell's worker process: the same one-thread XLA as local workers
# (results then match the local backend bit for bit), and the compile cache settings
# (a cache folder the caller chose; otherwise each node uses its own default one).
_PASSED_ENV = ("JAX_COMPILATION_CACHE_DIR", "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS",
               "JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES")


def import_ray():
    """The `ray` module, or a StudyError that says how to install it."""
    try:
        import ray
    except ImportError:
        raise StudyError(RAY_MISSING) from None
    return ray


def worker_env() -> dict[str, str]:
    """Environment variables every cell task runs with."""
    env = numerics_env()
    env.update({k: os.environ[k] for k in _PASSED_ENV if k in os.environ})
    if env.get(COMPILE_CACHE_VAR) == default_compile_cache_dir():
        del env[COMPILE_CACHE_VAR]  # this machine's default, not necessarily a node's
    return env


def _run_cell_task(fn_ref: tuple[str, str], job: CellJob, data: CellData, queue: Any
                   ) -> tuple[dict[str, Any], dict[str, bytes]]:
    """Body of a cell's Ray task: train in a scratch folder, return (result, files)."""
    set_numerics_env()  # also unsets what runtime_env cannot (a cluster's own shell)
    pin_to_one_core()  # as a local worker is: XLA compiles for the cores it may use
    fn = _resolve(*fn_ref)
    pid = os.getpid()

    def report(msg: dict[str, Any]) -> None:
        queue.put_nowait({**msg, "worker_pid": pid})

    report({"cell": job.name, "episode": 0, "episodes": 0, "phase": "start"})
    with tempfile.TemporaryDirectory(prefix="mixreplay-cell-") as scratch:
        local = dataclasses.replace(job, run_dir=scratch)
        result = fn(local, report, data=data)
        cell_dir = local.cell_dir
        files = {
            str(p.relative_to(cell_dir)): p.read_bytes()
            for p in sorted(cell_dir.rglob("*"))
            if p.is_file()
        }
    return result, files


def _store_cell_files(cell_dir: Path, files: dict[str, bytes], result_name: str) -> None:
    """Write a finished cell's files atomically, the result file last."""
    for rel in sorted(files, key=lambda r: r == result_name):
        target = (cell_dir / rel).resolve()
        if cell_dir.resolve() not in target.parents:
            raise ValueError(f"cell file {rel!r} points outside {cell_dir}")
        target.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_bytes(target, files[rel])


def task_failure(error: Exception, cell: str) -> Exception:
    """What the driver raises for a cell's failed Ray task: a refusal by its message
    only, an OSError of the worker (a full disk, a folder it cannot write) as the same
    OSError, naming its file (one line, as the local backend reports it), anything else
    with the task's traceback."""
    cause = getattr(error, "cause", None)
    if isinstance(cause, MixreplayError):
        return StudyError(str(cause))
    if isinstance(cause, OSError):
        return OSError(cause.errno, cause.strerror, cause.filename, None, cause.filename2)
    return StudyError(f"cell {cell} failed on Ray: {error}")


def _probe(address: str, timeout: float = 5.0) -> None:
    """Fail fast if nothing listens at HOST:PORT (Ray itself waits minutes)."""
    if "://" in address or address == "auto" or ":" not in address:
        return
    host, _, port = address.rpartition(":")
    if not port.isdigit():
        raise ValueError(f"expected HOST:PORT, got {address!r}")
    with socket.create_connection((host.strip("[]"), int(port)), timeout=timeout):
        pass


class RayBackend:
    """Cells as Ray tasks on a cluster (`address`) or on a local Ray instance (None)."""

    name = "ray"
    shares_data = True  # the datasets go into Ray's object store once

    def __init__(self, address: str | None = None, *, cpus_per_cell: float = 1.0,
                 max_retries: int = 3):
        self.ray = import_ray()
        self.address = address
        self.cpus_per_cell = cpus_per_cell
        self.max_retries = max_retries

    def _init(self) -> bool:
        """Connect (or start a local instance); True if this call started Ray."""
        ray = self.ray
        if ray.is_initialized():
            return False
        kwargs: dict[str, Any] = {"log_to_driver": False, "include_dashboard": False}
        if self.address:
            try:
                _probe(self.address)
                ray.init(address=self.address, **kwargs)
            except (ConnectionError, OSError, RuntimeError, ValueError) as e:
                raise StudyError(
                    f"--address {self.address}: cannot connect to a Ray cluster there ({e}). "
                    "Start one with `ray start --head`, or omit --address for a local instance."
                ) from None
        else:
            # A local instance needs no outside address; MIXREPLAY_RAY_NODE_IP can pin
            # it to one (e.g. a loopback address other than 127.0.0.1, which Ray
            # would otherwise swap for the machine's interface address).
            node_ip = os.environ.get("MIXREPLAY_RAY_NODE_IP")
            if node_ip:
                kwargs["_node_ip_address"] = node_ip
            # "local": a new instance, not whatever cluster this machine last started.
            ray.init(address="local", **kwargs)
        return True

    def map(self, fn: CellFn, jobs: list[CellJob], on_message: OnMessage | None = None, *,
            data: CellData | None = None) -> list[dict[str, Any]]:
        """[fn(job, report, data=data) for job in jobs] as Ray tasks; files land on this disk.

        `data` (the datasets and mixed buffers the jobs read) goes into the object
        store once.
        """
        if not jobs:
            return []
        if data is None:
            raise StudyError("the Ray backend needs the cells' data in memory (map(data=...))")
        ray = self.ray
        started = self._init()
        try:
            from ray.util.queue import Empty, Queue

            queue = Queue(actor_options={"num_cpus": 0})
            data_ref = ray.put(data)
            task = ray.remote(_run_cell_task).options(
                num_cpus=self.cpus_per_cell,
                max_retries=self.max_retries,
                retry_exceptions=False,
                runtime_env={"env_vars": worker_env()},
            )
            ref_fn = _fn_ref(fn)
            pending = {task.remote(ref_fn, job, data_ref, queue): i for i, job in enumerate(jobs)}
            index_of = {job.name: i for i, job in enumerate(jobs)}
            results: list[Any] = [None] * len(jobs)

            def drain() -> None:
                while True:
                    try:
                        msg = queue.get_nowait()
                    except Empty:
                        return
                    if on_message is not None and msg.get("phase") != "start":
                        on_message(index_of[msg["cell"]], msg)

            while pending:
                ready, _ = ray.wait(list(pending), num_returns=1, timeout=0.25)
                drain()
                for ref in ready:
                    i = pending.pop(ref)
                    try:
                        result, files = ray.get(ref)
                    except Exception as e:  # a RayTaskError carries the remote traceback
                        raise task_failure(e, jobs[i].name) from None
                    _store_cell_files(jobs[i].cell_dir, files, RESULT_FILE)
                    results[i] = result
            drain()
            return results
        finally:
            if started:
                ray.shutdown()
