"""Independent jobs in worker processes, one per core, each pinned and XLA on one thread.

On this project's CPUs, one pinned single-threaded XLA process per core beats both
multi-threaded XLA and vmapping seeds in one process, so sweeps go through
`map_pinned`. Workers are started with multiprocessing 'spawn' and set `XLA_FLAGS`
(and the BLAS thread counts) before anything imports jax; the job function is named
by module and qualified name and imported in the worker after that. Messages and
results travel over multiprocessing queues (plain dicts and numbers); nothing here
loads data or checkpoints.

Every process started here (`start_process`) ends with the process that started it:
it asks Linux for SIGKILL when its parent dies (`prctl(PR_SET_PDEATHSIG)`; a thread
watching the parent's id where that is unavailable), so a driver killed by SIGKILL
leaves no worker training and writing into its run folder. It also inherits the
lock files its parent holds (`fileio.held_locks`, the same open file), so a lock
such as the run folder's is free only once the parent and all its workers have ended.
"""

from __future__ import annotations

import ctypes
import importlib
import multiprocessing as mp
import os
import queue
import signal
import threading
import time
import traceback
from collections.abc import Callable, Iterable
from typing import Any

from mixreplay.errors import MixreplayError

XLA_ONE_THREAD = "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"
_THREAD_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


class WorkerError(RuntimeError):
    """A job raised in its worker (the message names the item and holds its traceback)."""


class JobRefused(MixreplayError, RuntimeError):
    """A job raised a MixreplayError in its worker; the message is that error's (one line,
    naming the file or cell at fault)."""


def available_cores() -> list[int]:
    """The CPU cores this process may run on."""
    return sorted(os.sched_getaffinity(0))


def _one_thread_flags(flags: str) -> str:
    """`flags` with XLA's threading flags replaced by the one-thread ones."""
    ours = XLA_ONE_THREAD.split()
    names = {f.lstrip("-").split("=")[0] for f in ours}
    kept = [f for f in flags.split() if f.lstrip("-").split("=")[0] not in names]
    return " ".join([*kept, *ours])


_FIXED_ENV = {**_THREAD_ENV, "JAX_ENABLE_X64": "0"}
_UNSET_ENV = ("JAX_DEFAULT_MATMUL_PRECISION", "JAX_DISABLE_JIT", "JAX_DEFAULT_DTYPE_BITS")
"""Variables that change JAX's numerics if the caller's shell happens to set them."""


def numerics_env(environ: Any = None) -> dict[str, str]:
    """The environment variables that decide the study's numerics, as every process of
    a study sets them (whatever the caller's shell holds): XLA on one thread, one BLAS
    thread, 32-bit JAX. The caller's other XLA flags are kept."""
    environ = os.environ if environ is None else environ
    return {"XLA_FLAGS": _one_thread_flags(environ.get("XLA_FLAGS", "")), **_FIXED_ENV}


COMPILE_CACHE_VAR = "JAX_COMPILATION_CACHE_DIR"
_CACHE_THRESHOLDS = {"JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0",
                     "JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES": "0"}
"""Cache every program, however fast it compiled (jax's default skips those under 1 s)."""


def default_compile_cache_dir(environ: Any = None) -> str:
    """$XDG_CACHE_HOME/mixreplay/jax (~/.cache/mixreplay/jax): the persistent compilation
    cache when JAX_COMPILATION_CACHE_DIR is not set."""
    environ = os.environ if environ is None else environ
    base = environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "mixreplay", "jax")


def compile_cache_env(environ: Any = None) -> dict[str, str]:
    """The persistent compilation cache every process of a study shares (jax's variables):
    the caller's JAX_COMPILATION_CACHE_DIR (set to an empty value, no cache), else
    `default_compile_cache_dir()`; every program cached unless the caller set the
    thresholds. A worker then loads what another process compiled instead of compiling
    it again (the same executable: results do not change), and so does the next run."""
    environ = os.environ if environ is None else environ
    env = {COMPILE_CACHE_VAR: environ.get(COMPILE_CACHE_VAR, default_compile_cache_dir(environ))}
    env.update({k: environ.get(k, v) for k, v in _CACHE_THRESHOLDS.items()})
    return env


def set_compile_cache_env() -> None:
    """Set `compile_cache_env()` in this process (and so in the processes it starts); if
    this process has imported jax already, in its config too."""
    import sys

    env = compile_cache_env()
    os.environ.update(env)
    jax = sys.modules.get("jax")
    if jax is not None:
        jax.config.update("jax_compilation_cache_dir", env[COMPILE_CACHE_VAR] or None)
        jax.config.update("jax_persistent_cache_min_compile_time_secs",
                          float(env["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"]))
        jax.config.update("jax_persistent_cache_min_entry_size_bytes",
                          int(env["JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES"]))


def pin_to_one_core(core: int | None = None) -> None:
    """Pin this process to one core (`core`, or one of its allowed cores chosen by pid).

    XLA's CPU compiler splits work by the number of cores the process may use, which
    changes the numbers: every process that trains or evaluates a cell runs on one
    core (before JAX starts), so results do not depend on where it runs."""
    cores = available_cores()
    os.sched_setaffinity(0, {core if core is not None else cores[os.getpid() % len(cores)]})


def set_numerics_env() -> None:
    """Set `numerics_env()` in this process (and so in the processes it starts), and the
    shared compilation cache (`set_compile_cache_env`).

    XLA reads its flags when JAX first starts its backend: call this before any JAX
    computation of the process (the CLI does it first thing; workers before importing
    the job's module)."""
    os.environ.update(numerics_env())
    for k in _UNSET_ENV:
        os.environ.pop(k, None)
    set_compile_cache_env()


def _fn_ref(fn: Callable) -> tuple[str, str]:
    module, qualname = getattr(fn, "__module__", None), getattr(fn, "__qualname__", "")
    if not module or "<" in qualname or module == "__main__":
        raise ValueError(
            f"map_pinned needs a module-level function importable by name, got {fn!r} "
            "(no lambdas, local functions or functions defined in __main__)"
        )
    return module, qualname


def _resolve(module: str, qualname: str) -> Callable:
    obj: Any = importlib.import_module(module)
    for part in qualname.split("."):
        obj = getattr(obj, part)
    return obj


_PR_SET_PDEATHSIG = 1


def _watch_parent(parent_pid: int) -> None:
    while os.getppid() == parent_pid:
        time.sleep(0.2)
    os.kill(os.getpid(), signal.SIGKILL)


def die_with_parent(parent_pid: int) -> None:
    """Have this process killed (SIGKILL) as soon as process `parent_pid`, which started
    it, dies; at once if it already has.

    Linux's parent-death signal fires when the *thread* that started this process ends:
    `start_process` is called by the thread that waits for its processes to end (as
    `map_pinned` and the study's side stages do), so it outlives them."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        if libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0) != 0:
            raise OSError(ctypes.get_errno(), "prctl failed")
    except (OSError, AttributeError):  # not Linux: watch the parent's id instead
        threading.Thread(target=_watch_parent, args=(parent_pid,), daemon=True,
                         name="mixreplay-parent-watch").start()
    if os.getppid() != parent_pid:  # the parent died before the signal was asked for
        os.kill(os.getpid(), signal.SIGKILL)


class _InheritedFd:
    """A file descriptor a spawned process receives: the same open file (and so the
    same `flock` lock) as its parent's, kept open until the process ends."""

    def __init__(self, fd: int):
        self.fd = fd

    def __reduce__(self) -> Any:
        from multiprocessing import reduction

        # While multiprocessing spawns a process, DupFd hands it the descriptor.
        return (_inherited_fd, (reduction.DupFd(self.fd),))


def _inherited_fd(dup: Any) -> int:
    return dup.detach()


_INHERITED_LOCKS: list[Any] = []
"""The lock files this process inherited, open until it ends."""


def _process_main(parent_pid: int, locks: list[int], target: Callable, args: tuple) -> None:
    from mixreplay.fileio import adopt_lock

    die_with_parent(parent_pid)
    # Held (and passed on to the processes this one starts) until this process ends.
    _INHERITED_LOCKS.extend(adopt_lock(fd) for fd in locks)
    target(*args)


def start_process(ctx: Any, target: Callable, args: tuple, **kwargs: Any) -> Any:
    """Start `target(*args)` in a new process of multiprocessing context `ctx` (e.g.
    'spawn'): it dies with this process (`die_with_parent`) and holds this process's
    lock files (`fileio.held_locks`) until it ends. `kwargs` go to `ctx.Process`."""
    from mixreplay.fileio import held_locks  # not at import: numpy after set_numerics_env

    locks = [_InheritedFd(fh.fileno()) for fh in held_locks()]
    proc = ctx.Process(target=_process_main, args=(os.getpid(), locks, target, args), **kwargs)
    proc.start()
    return proc


def _worker(core: int, fn_ref: tuple[str, str], tasks: Any, results: Any) -> None:
    # Before any import of jax: one XLA thread, pinned to one core.
    set_numerics_env()
    pin_to_one_core(core)
    try:
        fn = _resolve(*fn_ref)
    except Exception:
        results.put(("fatal", -1, traceback.format_exc()))
        return
    while True:
        task = tasks.get()
        if task is None:
            return
        index, item = task

        def report(msg: Any, _index: int = index) -> None:
            results.put(("message", _index, msg))

        try:
            value = fn(item, report)
        except MixreplayError as e:  # a refusal the job explains itself: its message only
            results.put(("refused", index, str(e)))
            continue
        except OSError as e:  # e.g. a full disk: the error itself, naming its file
            results.put(("oserror", index, (e.errno, e.strerror or str(e), e.filename,
                                            e.filename2)))
            continue
        except BaseException:
            results.put(("error", index, traceback.format_exc()))
            continue
        results.put(("result", index, value))


def map_pinned(
    fn: Callable[[Any, Callable[[Any], None]], Any],
    items: Iterable[Any],
    *,
    workers: int | None = None,
    on_message: Callable[[int, Any], None] | None = None,
) -> list[Any]:
    """[fn(item, report) for item in items], the calls spread over pinned worker processes.

    `fn` must be a module-level function. `workers` defaults to the number of usable
    cores; worker i is pinned to core (first + i) modulo their number, `first` taken from
    this process's id, so that studies started together on one machine do not all begin
    on the same core (which core does not change the numbers: each worker may use exactly
    one). `report(msg)`
    inside `fn` sends a small message (a dict of plain types) to the parent, where
    `on_message(item_index, msg)` receives it. Results come back in the order of
    `items`. If a job raises, the others are stopped and WorkerError names the item;
    a MixreplayError raised by a job is raised again as JobRefused (its message), an
    OSError (a full disk, a folder that cannot be written) as an OSError of the same
    errno and file names, so the caller reports it as one line.
    """
    items = list(items)
    if not items:
        return []
    ref = _fn_ref(fn)
    cores = available_cores()
    n_workers = min(len(items), workers or len(cores))
    if n_workers < 1:
        raise ValueError(f"workers must be at least 1, got {workers}")
    first = os.getpid() % len(cores)
    ctx = mp.get_context("spawn")
    tasks, results = ctx.Queue(), ctx.Queue()
    for task in enumerate(items):
        tasks.put(task)
    for _ in range(n_workers):
        tasks.put(None)
    # Spawned children inherit the environment at start: set the thread limits there too,
    # in case the parent's __main__ (re-imported by spawn) imports jax first.
    saved = {k: os.environ.get(k) for k in ("XLA_FLAGS", *_FIXED_ENV, *_UNSET_ENV,
                                            COMPILE_CACHE_VAR, *_CACHE_THRESHOLDS)}
    set_numerics_env()
    procs = []
    try:
        for i in range(n_workers):
            procs.append(start_process(
                ctx, _worker, (cores[(first + i) % len(cores)], ref, tasks, results),
                daemon=True))
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    out: dict[int, Any] = {}
    try:
        while len(out) < len(items):
            try:
                kind, index, payload = results.get(timeout=0.5)
            except queue.Empty:
                dead = [p for p in procs if p.exitcode not in (None, 0)]
                if dead:
                    raise WorkerError(
                        f"a worker process died (exit code {dead[0].exitcode}) with "
                        f"{len(items) - len(out)} job(s) unfinished"
                    ) from None
                if all(p.exitcode == 0 for p in procs):
                    # All exited cleanly; drain what is left on the queue.
                    try:
                        kind, index, payload = results.get(timeout=2.0)
                    except queue.Empty:
                        raise WorkerError("workers exited with jobs unfinished") from None
                else:
                    continue
            if kind == "message":
                if on_message is not None:
                    on_message(index, payload)
            elif kind == "result":
                out[index] = payload
            elif kind == "refused":
                raise JobRefused(payload)
            elif kind == "oserror":
                code, reason, filename, filename2 = payload
                raise OSError(code, reason, filename, None, filename2)
            elif kind == "error":
                raise WorkerError(f"job {index} (item {items[index]!r}) failed:\n{payload}")
            else:
                raise WorkerError(f"worker could not import {ref[0]}.{ref[1]}:\n{payload}")
    finally:
        for proc in procs:
            if proc.is_alive() and len(out) < len(items):
                proc.terminate()
        for proc in procs:
            proc.join(timeout=5)
            if proc.is_alive():
                proc.kill()
                proc.join()
    return [out[i] for i in range(len(items))]
