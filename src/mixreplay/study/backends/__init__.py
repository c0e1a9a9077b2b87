"""Where the cells run: `make_backend` picks a backend by its --backend name.

- `base`: the `Backend` interface and its callback types (`CellFn`, `OnMessage`).
- `local`: cells in pinned worker processes on this machine (`pinned_workers.map_pinned`).
- `pinned_workers`: independent jobs in spawned processes, one per core, XLA on one
  thread; also the numerics environment every process of a study sets.
- `ray_cluster`: cells as Ray tasks (Ray is optional; imported only for --backend ray).

Imports point one way: `local` and `ray_cluster` import `base` and `pinned_workers`,
never this package's `__init__`. Importing the package imports no jax (the command
line imports `pinned_workers` before it sets the numerics environment, and spawned
workers import it before they do).
"""

from __future__ import annotations

from mixreplay.study.backends.base import Backend, CellFn, OnMessage
from mixreplay.study.backends.local import LocalBackend

__all__ = ["Backend", "CellFn", "LocalBackend", "OnMessage", "make_backend"]


def make_backend(name: str, *, address: str | None = None, workers: int = 0) -> Backend:
    """The backend called `name`: 'local' (pinned processes) or 'ray' (ray_cluster)."""
    from mixreplay.study.run_folder import StudyError  # imports jax: not at package import

    if name == "local":
        if address is not None:
            raise StudyError("--address is only used with --backend ray")
        return LocalBackend(workers)
    if name == "ray":
        from mixreplay.study.backends.ray_cluster import RayBackend

        return RayBackend(address)
    raise StudyError(f"--backend {name!r}: allowed values are 'local', 'ray'")
