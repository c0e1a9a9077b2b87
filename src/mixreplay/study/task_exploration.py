"""Self-exploration on any task: a learner trained from scratch collects its own experience.

The counterpart of ObstacleNav's `tasks.obstacle_nav.self_exploration` for the other tasks: the
study's learner, in online mode with the study's update schedule, acts from its first
episode (its exploration noise: Gaussian for Box actions) and learns from what it has
collected, until `transitions` transitions are collected; those, in the order collected,
are the self-exploration dataset. A JAX task runs in jitted chunks of episodes
(`training_loop.collect_episodes`), a host task episode by episode in Python
(`host_training_loop.collect_host_episodes`). Deterministic for a seed: run again, it
collects the same transitions.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import jax
import numpy as np

from mixreplay.data.transition import Transition

CHUNK_EPISODES = 10
"""Episodes per jitted chunk (and per progress update)."""


@dataclass(frozen=True)
class Explored:
    """What the self-exploration collected, and how its agent did."""

    transitions: Transition
    """The first `transitions` transitions, in the order collected."""
    episodes: int
    """Episodes played."""
    updates: int
    """Learner updates done."""
    success_rate: float
    """Percentage of its episodes that were successes (the task's rule)."""
    mean_return: float
    """Mean return of its episodes."""


def explore_task(task: Any, transitions: int, seed: int, train_cfg: Any, learner_cfg: Any,
                 console: Any = None) -> Explored:
    """Collect `transitions` transitions of `task` with a learner trained from scratch
    (`train_cfg` in mode 'online'; data seed `seed`)."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeRemainingColumn

    from mixreplay.study.training_loop import collect_episodes, flatten_collected, init_train

    key = jax.random.fold_in(jax.random.PRNGKey(seed), 0)
    state = init_train(key, train_cfg, learner_cfg, task)
    host = task.spec.kind == "host"
    env = None
    if host:
        from mixreplay.study.host_training_loop import collect_host_episodes

        env = task.make()
    parts: list[Transition] = []
    returns: list[float] = []
    successes: list[bool] = []
    have = 0
    try:
        with Progress("{task.description}", BarColumn(), MofNCompleteColumn(),
                      TimeRemainingColumn(), console=console,
                      disable=console is None) as bar:
            job = bar.add_task("self-exploration", total=transitions)
            while have < transitions:
                if host:
                    state, log, trs, active = collect_host_episodes(state, env,
                                                                    CHUNK_EPISODES)
                else:
                    state, log, trs, active = collect_episodes(state, CHUNK_EPISODES)
                part = flatten_collected(trs, active)
                parts.append(part)
                have += part.size
                returns.extend(np.asarray(log.episode_return, np.float64).tolist())
                successes.extend(np.asarray(log.success, bool).tolist())
                bar.update(job, completed=min(have, transitions))
    finally:
        if env is not None:
            env.close()
    data = Transition.concatenate(parts).take(np.arange(transitions))
    return Explored(data, int(state.episode), int(state.updates),
                    100.0 * float(np.mean(successes)), float(np.mean(returns)))
