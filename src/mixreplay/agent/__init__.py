"""The learner: MADDPG-style DDPG (networks, update, acting) and its checkpoints."""

from mixreplay.agent.checkpoint import (
    CheckpointError,
    load_checkpoint,
    params_hash,
    save_checkpoint,
)
from mixreplay.agent.ddpg import (
    LearnerConfig,
    LearnerState,
    act,
    gumbel_softmax,
    init_learner,
    update,
)

__all__ = [
    "CheckpointError",
    "LearnerConfig",
    "LearnerState",
    "act",
    "gumbel_softmax",
    "init_learner",
    "load_checkpoint",
    "params_hash",
    "save_checkpoint",
    "update",
]
