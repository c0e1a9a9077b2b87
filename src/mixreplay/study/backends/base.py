"""The backend interface: what the study runner asks of a backend, and its callback types.

A backend runs `train_cell` on a list of `CellJob`s and streams their progress
messages back. This module imports no backend (and, at import time, nothing that
imports jax): the backends import it.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any, Protocol

if TYPE_CHECKING:
    from mixreplay.study.run_folder import CellData, CellJob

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
