"""The course disturbance (DESIGN.md, "Course disturbance").

Once every second of simulated time, starting at the first step, independent
uniform(-1, 1) kicks are added to the velocity components the system declares
(vx, vy, omega for the planar quadrotor, in m/s, m/s, rad/s).  As in the
course simulator, the kick is added to the state reached by step ``i`` when
``i`` is a multiple of the number of steps per second.  The kicks are drawn
from their own seeded generator, so the same seed gives the same kicks on
every plant and whatever the controller does.
"""

from __future__ import annotations

import numpy as np

__all__ = ["CourseDisturbance"]


class CourseDisturbance:
    """Seeded kick schedule: ``kick(i)`` returns the kick after step ``i`` or None."""

    def __init__(self, dt: float, steps: int, indices, *, seed: int = 0, period: float = 1.0,
                 amplitude: float = 1.0):
        self.every = max(1, int(round(period / dt)))
        self.indices = tuple(indices)
        rng = np.random.default_rng([seed, 0xD157])
        n_kicks = steps // self.every + 1
        self._kicks = rng.uniform(-amplitude, amplitude, size=(n_kicks, len(self.indices)))

    def kick(self, i: int):
        if i % self.every:
            return None
        j = i // self.every
        if j >= len(self._kicks):
            return None
        return self._kicks[j]
