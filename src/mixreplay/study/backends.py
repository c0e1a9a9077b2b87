"""Where the cells run: the `Backend` interface, the local backend, and `make_backend`.

A backend runs `train_cell` on a list of `CellJob`s and streams their progress
messages back. 'local' runs them in pinned worker processes on this machine
(`study.parallel.map_pinned`); 'ray' as Ray tasks (`study.ray_backend`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Protocol

from mixreplay.study.run_folder import CellData, CellJob, StudyError

CellFn = Callable[..., dict[str, Any]]
"""`train_cell(job, report, *, data=None) -> result` (a module-level function)."""
OnMessage = Callable[[int, dict[str, Any]], None]
"""Receives (index of the job, progress message)."""


class Backend(Protocol):
    """Runs cells; the study runner needs nothing else of a backend."""

    name: str
    """Its --backend value."""
    shares_data: bool
    """True if it hands the cells the datasets in memory (`map`'s `data`); False if
    each cell loads them from disk (then `data` is ignored and need not be built)."""

    def map(self, fn: CellFn, jobs: list[CellJob], on_message: OnMessage | None = None, *,
            data: CellData | None = None) -> list[dict[str, Any]]:
        """[fn(job, report, ...) for job in jobs], the cells' files in their run folder."""
        ...


class LocalBackend:
    """Cells in worker processes on this machine, one per core, each pinned (map_pinned)."""

    name = "local"
    shares_data = False  # spawned workers load from disk (no pickled data between processes)

    def __init__(self, workers: int = 0):
        self.workers = workers or None

    def map(self, fn: CellFn, jobs: list[CellJob], on_message: OnMessage | None = None, *,
            data: CellData | None = None) -> list[dict[str, Any]]:
        """[fn(job, report) for job in jobs], spread over pinned worker processes."""
        from mixreplay.study.parallel import map_pinned

        return map_pinned(fn, jobs, workers=self.workers, on_message=on_message)


def make_backend(name: str, *, address: str | None = None, workers: int = 0) -> Backend:
    """The backend called `name`: 'local' (pinned processes) or 'ray' (study.ray_backend)."""
    if name == "local":
        if address is not None:
            raise StudyError("--address is only used with --backend ray")
        return LocalBackend(workers)
    if name == "ray":
        from mixreplay.study.ray_backend import RayBackend

        return RayBackend(address)
    raise StudyError(f"--backend {name!r}: allowed values are 'local', 'ray'")
