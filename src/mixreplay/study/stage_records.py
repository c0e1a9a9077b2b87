"""The records of the study's set-up stages (`stages/NAME.json` of the run folder).

A dataset stage (self-exploration, demonstrations) records which dataset it made or was
given (`DATASET_KEYS`, written by `write_dataset_record`) and returns it as a
`SourceDataset`; the evaluation layouts' stage records `EVAL_LAYOUT_KEYS`. Run again, a
stage reads its record (`read_stage_record`) and reuses it when the settings match; an
unreadable record is reported and the stage redone. The stages themselves are the
task's: ObstacleNav's in `tasks.obstacle_nav.stages`, any other task's in
`study.task_stages`, dispatched by `study.setup_stages`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rich.markup import escape

from mixreplay.fileio import write_json
from mixreplay.study.cell import load_source
from mixreplay.study.run_folder import DatasetRef, StudyError, read_stage, stage_path

__all__ = ["DATASET_KEYS", "EVAL_LAYOUT_KEYS", "SourceDataset", "read_stage_record",
           "write_dataset_record"]


@dataclass
class SourceDataset:
    """A source dataset of the study: its reference and, once loaded, its transitions."""

    ref: DatasetRef
    transitions: Any = None  # Transition, if loaded

    def load(self) -> Any:
        """The transitions (loaded from disk, digest-checked, on first use)."""
        if self.transitions is None:
            self.transitions = load_source(self.ref)
        return self.transitions


DATASET_KEYS = ("dataset_id", "data_dir", "digest")
"""The keys every dataset stage's record holds (the `DatasetRef` of its dataset)."""

EVAL_LAYOUT_KEYS = ("seeds", "solvable", "length", "min_steps", "physics_solved",
                    "physics_steps", "physics_lower_bound")
"""The keys of stages/eval_layouts.json: the layout seeds, the hard-disk oracle's verdict
per seed and the physics planner's (see `study.run_folder`)."""


def read_stage_record(out: Path, name: str, keys: tuple[str, ...], console: Any
                      ) -> dict[str, Any] | None:
    """The record of stage `name` in run folder `out` (it must hold `keys`); None if there
    is none or it is unreadable (the stage is redone: an unreadable record is reported on
    `console`, default stderr)."""
    try:
        return read_stage(out, name, keys)
    except StudyError as e:
        if console is None:
            from rich.console import Console

            console = Console(stderr=True)
        console.print(f"[yellow]{escape(str(e))}[/]; redoing the stage", highlight=False,
                      soft_wrap=True)
        return None


def write_dataset_record(out: Path, name: str, source: SourceDataset, **fields: Any
                         ) -> SourceDataset:
    """Record dataset stage `name`: `source`'s reference (`DATASET_KEYS`, and its kind
    unless it is a mixreplay dataset) and `fields` (the stage's settings); returns
    `source`."""
    ref = source.ref
    kind = {} if ref.kind == "mixreplay" else {"kind": ref.kind}
    write_json(stage_path(out, name), {"dataset_id": ref.dataset_id, "data_dir": ref.data_dir,
                                       "digest": ref.digest, **kind, **fields})
    return source
