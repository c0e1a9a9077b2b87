"""Energy pumping on `MountainCarContinuous-v0`: full force in the direction of motion.

Pushing along the velocity adds kinetic energy on every swing, so the car rocks higher
each time until it crests the right hill. At rest (the start) it pushes left, the side
the valley's slope gives the longer run-up.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from mixreplay.tasks.demonstrators.base import TaskDemonstrator


class EnergyPumping(TaskDemonstrator):
    """`action = high` if the velocity is positive, `low` otherwise."""

    name = "energy"

    def act(self, obs: Any) -> np.ndarray:
        velocity = float(np.asarray(obs)[1])
        return self.high.copy() if velocity > 0.0 else self.low.copy()
