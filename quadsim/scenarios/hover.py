"""``hover``: the hover thrust, no feedback (ilqr2022, 10 s).

An open-loop check of the plant: at rest at the origin with ``u = (m g/2, m g/2)``
the drone must not move.
"""

from __future__ import annotations

import numpy as np

from ..metrics import position_error
from ..params import get_params
from ..planar import hover_control
from .base import Criterion, Scenario


class OpenLoop:
    """``u_n`` from a fixed sequence (the last one held beyond its end)."""

    def __init__(self, controls):
        self.controls = np.atleast_2d(np.asarray(controls, dtype=float))

    def __call__(self, z, i):
        return self.controls[min(i, len(self.controls) - 1)].copy()


def build(name: str) -> Scenario:
    p = get_params("ilqr2022")
    steps = 1000
    ref = np.zeros((steps + 1, 6))
    return Scenario(
        name=name, params=p, x0=np.zeros(6), steps=steps,
        controller_factory=lambda sc: OpenLoop(hover_control(sc.params)),
        reference=ref,
        description="Hover thrust m g / 2 on each rotor, no feedback, from rest at the origin.",
        criteria=[Criterion("max distance from the start [m]",
                            lambda t: float(np.max(position_error(t))), 1e-6)],
    )
