"""The resumable chunk loop shared by `mixreplay explore` and the study's cells.

Training runs in chunks (of `checkpoint_every` episodes, built on
`study.train.train_episodes` or `collect_episodes`). After each chunk its outputs
are written first, then the training state that commits them, then progress is
reported; a kill at any instant thus resumes from the last committed chunk and
ends with the same result as an uninterrupted run. Loading the saved state is the
caller's (each keeps it in its own files).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar

State = TypeVar("State")
Output = TypeVar("Output")


def run_chunks(
    state: State,
    *,
    finished: Callable[[State], bool],
    run_chunk: Callable[[State], tuple[State, Output]],
    write_chunk: Callable[[State, Output], Any],
    commit: Callable[[State, Output], None],
    progress: Callable[[State, Output], None] | None = None,
) -> State:
    """Run chunks until `finished(state)`: run, write its outputs, commit, report.

    `write_chunk(state, output)` writes what the chunk produced; `commit(state,
    output)` saves the training state (last: the chunk is then complete); `progress`
    is told after the commit.
    """
    while not finished(state):
        state, output = run_chunk(state)
        write_chunk(state, output)
        commit(state, output)
        if progress is not None:
            progress(state, output)
    return state
