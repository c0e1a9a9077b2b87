"""The local backend: cells in pinned worker processes on this machine."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from mixreplay.study.backends.base import CellFn, OnMessage
from mixreplay.study.backends.pinned_workers import map_pinned

if TYPE_CHECKING:
    from mixreplay.study.run_folder import CellData, CellJob


class LocalBackend:
    """Cells in worker processes on this machine, one per core, each pinned (map_pinned)."""

    name = "local"
    shares_data = False  # spawned workers load from disk (no pickled data between processes)

    def __init__(self, workers: int = 0):
        self.workers = workers or None

    def map(self, fn: CellFn, jobs: list[CellJob], on_message: OnMessage | None = None, *,
            data: CellData | None = None) -> list[dict[str, Any]]:
        """[fn(job, report) for job in jobs], spread over pinned worker processes."""
        return map_pinned(fn, jobs, workers=self.workers, on_message=on_message)
