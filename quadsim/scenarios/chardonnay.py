"""``chardonnay``, ``chardonnay_seated`` (issue 6; seed 003, Exercise 1).

The Flying Chardonnay shifts 4 m north, rest to rest, in 2 s (100 control
steps at 50 Hz), keeping as much of the drink as it can:

* ``chardonnay``: the course rule (DESIGN.md, "Spill"): maximise the kept
  level, i.e. minimise the largest |tan(theta + gamma)| along the run.
* ``chardonnay_seated``: the same, with the rod kept in compression by at
  least 1 N at every step (F <= -1 N), so that the cup stays pressed into
  its seat and the apparent gravity points into the cup all along.

Controller: :class:`controllers.nlmpc.ChardonnayNLMPC` (shrinking-horizon
NLMPC on the project's SQP).  The plant logs every physics step
(``substeps_log``) so the spill rule and the rod force are measured at 1 kHz.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from ..params import get_params
from ..spill import kept_percent, max_rod_force, physical_spill
from .base import Criterion, Scenario

__all__ = ["build", "STEPS", "TARGET", "terminal_errors", "controller_for"]

STEPS = 100
TARGET = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 4.0, 0.0])
SEATED_MIN_COMPRESSION = 1.0  # [N], the criterion
# the controller keeps 2 % more: its constraint holds at the control steps' both
# ends, the measure is taken at every physics step in between
SEATED_CONTROLLER_MARGIN = 1.02  # [N]


def terminal_errors(traj) -> dict:
    """Errors at t = 2 s (the state after the last control step)."""
    x = np.asarray(traj.states)[STEPS] if len(traj.states) > STEPS else np.full(8, np.nan)
    return {"rn": abs(x[6] - TARGET[6]), "rd": abs(x[7]), "speed": float(max(abs(x[0]), abs(x[1]))),
            "angle": float(max(abs(x[2]), abs(x[4]))), "rate": float(max(abs(x[3]), abs(x[5])))}


def _thrust_range_violation(traj) -> float:
    """Largest excursion of the commanded thrust outside [u_min, u_max] [N]."""
    u = np.asarray(traj.controls)
    lo, hi = traj.params["u_min"], traj.params["u_max"]
    return float(max(0.0, np.max(lo - u), np.max(u - hi)))


# Envelope corners where the nominal kept target is out of reach of any controller
# (docs/chardonnay.md, "Envelope"): the OCP solved with the TRUE plant's cup mass in the
# model -- the best a controller could do -- keeps less than the nominal target.  There
# the kept criterion is the true-model optimum minus KEPT_SLACK points; every other
# criterion (terminal accuracy, thrust, rod force) is unchanged.
KEPT_SLACK = 0.3  # [points]
TRUE_MODEL_OPTIMUM = {  # (scenario, cup-mass factor) -> the true-model plan's kept [%]
    ("chardonnay", 0.9): 83.60,         # closed loop with the true model: 83.36
    ("chardonnay_seated", 0.9): 81.18,  # closed loop with the true model: 81.11
}
# (Re-measured on 15 Dec with the Levenberg-Marquardt first solve: true-model plans 83.39 /
# 81.02 %, closed loop 83.37 / 80.97 %; the earlier, higher figures are kept: the stricter.)


@dataclass(frozen=True)
class CornerCriterion(Criterion):
    """A criterion whose target depends on the plant mismatch the run was flown with.

    ``corner_targets``: ``((mismatch key, factor, target), ...)``; the first entry
    that matches ``traj.mismatch`` gives the target, otherwise ``target``.
    """

    corner_targets: tuple = ()

    def target_for(self, traj) -> float:
        mm = getattr(traj, "mismatch", None) or {}
        for key, value, target in self.corner_targets:
            if abs(float(mm.get(key, 1.0)) - value) < 1e-9:
                return target
        return self.target

    def evaluate(self, traj) -> dict:
        return Criterion.evaluate(replace(self, target=self.target_for(traj)), traj)


def _kept_criterion(name: str, nominal: float) -> Criterion:
    corners = tuple(("cup_mass", f, round(opt - KEPT_SLACK, 2))
                    for (sc, f), opt in sorted(TRUE_MODEL_OPTIMUM.items()) if sc == name)
    return CornerCriterion("drink kept, course rule [%]", kept_percent, nominal, ">=", corner_targets=corners)


def controller_for(sc, **options):
    from controllers.nlmpc import ChardonnayNLMPC, NLMPCOptions

    opts = dict(sc.extras.get("nlmpc_options", {}), **options)
    return ChardonnayNLMPC(sc.params, steps=STEPS, target=TARGET, options=NLMPCOptions(**opts))


def _criteria(seated: bool):
    crit = [
        _kept_criterion("chardonnay_seated" if seated else "chardonnay", 82.0 if seated else 84.0),
        Criterion("|rn - 4| at 2 s [m]", lambda t: terminal_errors(t)["rn"], 0.05),
        Criterion("|rd| at 2 s [m]", lambda t: terminal_errors(t)["rd"], 0.05),
        Criterion("speed at 2 s [m/s]", lambda t: terminal_errors(t)["speed"], 0.05),
        Criterion("angles at 2 s [rad]", lambda t: terminal_errors(t)["angle"], 0.05),
        Criterion("thrust outside [0, 80] [N]", _thrust_range_violation, 0.0),
    ]
    if seated:
        crit += [
            Criterion("largest rod force [N]", max_rod_force, -SEATED_MIN_COMPRESSION),
            Criterion("time with apparent gravity out of the cup [%]",
                      lambda t: 100.0 * physical_spill(t).fraction_out, 0.0),
        ]
    return crit


def build(name: str) -> Scenario:
    if name not in ("chardonnay", "chardonnay_seated"):
        raise ValueError(f"{name!r} is not built by quadsim.scenarios.chardonnay")
    seated = name == "chardonnay_seated"
    p = get_params("chardonnay2021")
    # seated: the LM first solve with screening, 25 SQP iterations (measured 1.54-1.71 s,
    # plan 82.15 %, closed loop 82.10 %; 27 iterations: 1.80-2.24 s, 82.11 %; 24 stop one
    # iteration short: 81.51 %), see docs/chardonnay.md "Speed pass 3"
    options = ({"min_compression": SEATED_CONTROLLER_MARGIN, "first_screen": True,
                "first_iterations": 25} if seated else {})
    desc = ("Flying Chardonnay: rest-to-rest shift of 4 m north in 2 s (100 steps at 50 Hz), "
            "thrust in [0, 80] N, shrinking-horizon NLMPC minimising the largest cup tilt "
            "(course spill rule)")
    if seated:
        desc += ", with the rod kept in compression by at least 1 N (the cup stays seated)"
    return Scenario(
        name=name, params=p, x0=np.zeros(8), steps=STEPS,
        controller_factory=lambda sc: controller_for(sc),
        reference=None, waypoints=[(0.0, np.zeros(8)), (STEPS * p.dt, TARGET.copy())],
        description=desc + ".",
        criteria=_criteria(seated),
        # cup mass +-10 % and a 1 m/s headwind while flying north
        envelope=[{"cup_mass": 0.9}, {"cup_mass": 1.1}, {"wind_n": -1.0}],
        substeps_log=True,
        extras={"nlmpc_options": options, "target": TARGET.copy(), "seated": seated},
    )
