"""Gymnasium registration of `mixreplay/ObstacleNav-v0`."""

from __future__ import annotations

import gymnasium as gym

ENV_ID = "mixreplay/ObstacleNav-v0"


def register_envs() -> None:
    """Register the environment (idempotent)."""
    if ENV_ID in gym.registry:
        return
    gym.register(
        id=ENV_ID,
        entry_point="mixreplay.env.gym_env:ObstacleNavEnv",
        vector_entry_point="mixreplay.env.gym_env:ObstacleNavVectorEnv",
    )
