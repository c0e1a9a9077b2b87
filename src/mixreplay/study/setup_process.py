"""The set-up stages that do not need the self-exploration, in a second process.

On a machine with more than one usable core, `start_side_stages` starts a process
that records the demonstrations of every data seed and the evaluation layouts (the
stages of `study.setup_stages`, into the run folder, exactly as the study's own process
would: same environment, same core affinity), then, for the local backend, compiles
the cells' programs into the persistent compilation cache (`cell.compile_cell_programs`
in a worker pinned to one core, as the cells' workers are), while the study's process
collects the self-exploration. The study's process then calls the same stages, which
find their records and reuse them; if the second process failed, they simply do
the work (and raise what there is to raise). Nothing is passed between the processes
but the config and the run folder's path.
"""

from __future__ import annotations

import multiprocessing as mp
from pathlib import Path
from typing import Any

from mixreplay.study.backends.pinned_workers import available_cores, start_process


def _side(config: dict[str, Any], out: str, compile_cells: bool) -> None:
    from rich.console import Console

    from mixreplay.study.backends.pinned_workers import map_pinned, set_numerics_env
    from mixreplay.study.config import StudyConfig
    from mixreplay.study.run_folder import RESULT_FILE, cell_path
    from mixreplay.study.setup_stages import stage_demos, stage_eval_layouts

    set_numerics_env()
    cfg = StudyConfig.from_dict(config)
    quiet = Console(stderr=True, quiet=True)
    for ds in cfg.data_seed_list():
        stage_demos(cfg, Path(out), quiet, ds)
    stage_eval_layouts(cfg, Path(out), quiet)
    pending = [c for c in cfg.cells() if not (cell_path(out, *c) / RESULT_FILE).exists()]
    if compile_cells and pending:  # a finished study resumed needs no compilation
        from mixreplay.study.cell import compile_cell_programs

        map_pinned(compile_cell_programs, [config], workers=1)


class SideStages:
    """The second process (or none); `wait()` returns when it has ended."""

    def __init__(self, proc: Any = None):
        self.proc = proc

    def wait(self) -> bool:
        """Wait for the process; True if it finished its work."""
        if self.proc is None:
            return False
        self.proc.join()
        return self.proc.exitcode == 0

    def stop(self) -> None:
        """End the process if it still runs (the study stopped early); its stages
        resume or redo what it left unfinished."""
        if self.proc is not None and self.proc.is_alive():
            self.proc.terminate()
            self.proc.join(timeout=10)
            if self.proc.is_alive():
                self.proc.kill()
                self.proc.join()


def start_side_stages(cfg: Any, out: Path, backend: str) -> SideStages:
    """Start the demonstrations, the evaluation layouts and (local backend) the cells'
    compilation in a second process; a handle doing nothing if this process may use
    only one core or the study needs no stage there."""
    if len(available_cores()) < 2:
        return SideStages()
    ctx = mp.get_context("spawn")
    # It dies with this process and holds the run folder's lock while it runs.
    proc = start_process(ctx, _side, (cfg.to_dict(), str(out), backend == "local"),
                         daemon=False, name="mixreplay-side-stages")
    return SideStages(proc)
