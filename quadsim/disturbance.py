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

__all__ = ["CourseDisturbance", "kick_bound_study"]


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


def kick_bound_study(p, seeds, bound, *, mass: float = 1.0, steps: int = 1000, indices=(1, 3, 5), log=None):
    """Best-case reference points for every kick of the course disturbance, seed by seed.

    ``bound(k, kick) -> (reach, hold)`` [m] is evaluated at each kick step ``k``
    (the studies in ``scripts/sweep_lqr_hover.py`` and ``scripts/track_circle.py``
    pass their box-constrained iLQR bounds on the true plant ``p``).  Returns one
    row per seed ``{"seed", "mass", "reach_m": [...], "hold_m": [...]}``; ``log``
    (e.g. ``print``) gets a one-line summary per seed.
    """
    rows = []
    for s in seeds:
        d = CourseDisturbance(p.dt, steps, indices, seed=s)
        b = np.array([bound(k, d.kick(k)) for k in range(0, steps, d.every)])
        rows.append({"seed": s, "mass": mass, "reach_m": b[:, 0].tolist(), "hold_m": b[:, 1].tolist()})
        if log is not None:
            log(f"mass x{mass} seed {s}: worst kick: reach {b[:, 0].max():.3f} m, hold {b[:, 1].max():.3f} m "
                f"(hold per kick {np.round(b[:, 1], 3).tolist()})")
    return rows
