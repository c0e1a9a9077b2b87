"""The sweep's progress display: one bar for the whole sweep, one per running cell."""

from __future__ import annotations

from typing import Any

from mixreplay.study.run_folder import CellJob


class SweepProgress:
    """A rich progress display fed with the cells' messages (`on_message`)."""

    def __init__(self, jobs: list[CellJob], cells_done: int, episodes: int, *,
                 console: Any, enabled: bool = True, labels: list[str] | None = None):
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            TextColumn,
            TimeElapsedColumn,
            TimeRemainingColumn,
        )

        self.cells_total = len(jobs)
        self.cells_done = cells_done
        self.progress = Progress(
            TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
            TextColumn("{task.fields[info]}"), TimeElapsedColumn(), TimeRemainingColumn(),
            console=console, disable=not enabled,
        )
        self.overall = self.progress.add_task(
            "sweep (episodes)", total=len(jobs) * episodes, completed=cells_done * episodes,
            info=self._cells_info())
        self.labels = labels
        """The name shown for the job of each message index (None: the cell's name)."""
        self.cell_bars: dict[str, Any] = {}
        self.episodes_seen: dict[str, int] = {}

    def _cells_info(self) -> str:
        return f"{self.cells_done}/{self.cells_total} cells done"

    def __enter__(self) -> SweepProgress:
        self.progress.__enter__()
        return self

    def __exit__(self, *exc: Any) -> None:
        self.progress.__exit__(*exc)

    def on_message(self, index: int, msg: dict[str, Any]) -> None:
        """A cell's message: {cell, episode, episodes, phase[, success_rate]}."""
        name, episode = msg["cell"], int(msg["episode"])
        if self.labels is not None and 0 <= index < len(self.labels):
            name = self.labels[index]
        if msg["phase"] == "note":
            from rich.markup import escape

            self.progress.console.print(f"[yellow]{name}[/]: {escape(msg['note'])}", soft_wrap=True,
                                        highlight=False)
            return
        bars = self.cell_bars
        if name not in bars and msg["phase"] != "done":
            bars[name] = self.progress.add_task(f"  {name}", total=msg["episodes"],
                                                completed=episode, info="")
            self.episodes_seen[name] = episode
            self.progress.advance(self.overall, episode)
        self.progress.advance(self.overall, episode - self.episodes_seen.get(name, episode))
        self.episodes_seen[name] = episode
        if name in bars:
            rate = msg.get("success_rate")
            self.progress.update(bars[name], completed=episode,
                                 info="" if rate is None else f"eval success {rate:.0f}%")
        if msg["phase"] == "done":
            self.cells_done += 1
            if name in bars:
                self.progress.remove_task(bars.pop(name))
            self.progress.update(self.overall, info=self._cells_info())
