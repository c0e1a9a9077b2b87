"""Settings of the tiny studies the end-to-end tests run (seconds per study on 2 cores)."""

from __future__ import annotations


def tiny_toml(*, ratios: tuple[float, ...] = (0.0, 1.0), seeds: int = 2, episodes: int = 4,
              updates_per_episode: int = 2) -> str:
    """A study TOML: small datasets, buffer, batch and networks, one worker."""
    return f"""
ratios = [{", ".join(repr(float(p)) for p in ratios)}]
seeds = {seeds}
episodes = {episodes}
checkpoint_every = 2
exploration_transitions = 200
demo_transitions = 200
buffer_size = 200
eval_layouts = 4
batch_size = 16
updates_per_episode = {updates_per_episode}
workers = 1
[learner]
hidden = [16, 16]
"""
