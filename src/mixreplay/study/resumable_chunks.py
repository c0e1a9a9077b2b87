"""The resumable chunk loop shared by `mixreplay explore` and the study's cells.

Training runs in chunks (of `checkpoint_every` episodes, built on
`study.training_loop.train_episodes` or `collect_episodes`). After each chunk its outputs
are written first, then the training state that commits them, then progress is
reported; a kill at any instant thus resumes from the last committed chunk and
ends with the same result as an uninterrupted run. Loading the saved state is the
caller's (each keeps it in its own files).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar

from mixreplay.errors import MixreplayError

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


class NonFiniteLossError(MixreplayError, ValueError):
    """A chunk's training losses went NaN or infinite (the learner diverged)."""


def check_finite_losses(log: Any, last_episode: int, where: str) -> None:
    """Raise NonFiniteLossError naming `where` and the first episode whose losses (of the
    episodes with updates) are not finite.

    `log` is the chunk's `EpisodeLog` (one entry per episode, the last being
    `last_episode`); losses of episodes without updates are NaN by definition and are
    not checked.
    """
    import numpy as np

    updated = np.asarray(log.updates) > 0
    critic = np.asarray(log.critic_loss, np.float64)
    actor = np.asarray(log.actor_loss, np.float64)
    # The actor's loss is NaN by definition in an episode whose updates all skipped the
    # actor (policy_delay > 1), so only an infinite one counts; a NaN actor soon makes
    # the critic's loss NaN too.
    bad = updated & (~np.isfinite(critic) | np.isinf(actor))
    if bad.any():
        first = int(np.argmax(bad))
        episode = last_episode - updated.shape[0] + 1 + first
        losses = ", ".join(f"{name} {float(np.asarray(getattr(log, name))[first])}"
                           for name in ("critic_loss", "actor_loss"))
        raise NonFiniteLossError(
            f"{where}: the learner diverged at episode {episode} ({losses}); check the "
            "datasets (e.g. actions outside [0, 1]) and the learner settings (e.g. --lr)"
        )
