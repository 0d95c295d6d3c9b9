"""Scenarios: a task (parameters, start, length, reference, waypoints) plus its controller.

``quadsim.scenario(name)`` builds one; ``quadsim.scenario_names()`` lists them.
Each family of scenarios lives in its own module under ``quadsim/scenarios/``
with a ``build(name) -> Scenario`` function, so a scenario is only imported
(and any planning only done) when it is asked for.
"""

from __future__ import annotations

import importlib
import importlib.util
from dataclasses import dataclass
from typing import Callable

import numpy as np

from ..mismatch import Mismatch

__all__ = ["Scenario", "Criterion", "scenario", "scenario_names", "UnknownScenario", "SCENARIO_MODULES"]

# name -> module under quadsim.scenarios that builds it (DESIGN.md's names)
SCENARIO_MODULES = {
    "hover": "hover",
    "lqr_hover": "lqr",
    "tvlqr_circle": "lqr",
    "tvlqr_circle_pi4": "lqr",
    "ilqr_vertical": "ilqr",
    "ilqr_flip": "ilqr",
    "sqp_loop": "loop",
    "mpc_loop": "loop",
    "mpc_loop_seed": "loop",
    "chardonnay": "chardonnay",
    "chardonnay_seated": "chardonnay",
}


class UnknownScenario(KeyError):
    def __init__(self, name: str):
        self.name = name
        super().__init__(f"unknown scenario {name!r}; valid: {', '.join(scenario_names())}")

    def __str__(self) -> str:
        return self.args[0]


@dataclass(frozen=True)
class Criterion:
    """One success condition: ``metric(traj) <op> target``.

    Attributes:
        name: what is measured, with its unit (``"position RMS after 1 s [m]"``).
        metric: ``Trajectory -> float``.
        target: the bound.
        op: ``"<="`` or ``">="``.
    """

    name: str
    metric: Callable
    target: float
    op: str = "<="

    def evaluate(self, traj) -> dict:
        try:
            value = float(self.metric(traj))
        except Exception as exc:  # a failed run cannot be measured: it fails the criterion
            return {"name": self.name, "value": float("nan"), "target": self.target, "op": self.op,
                    "passed": False, "error": str(exc)}
        ok = value <= self.target if self.op == "<=" else value >= self.target
        return {"name": self.name, "value": value, "target": self.target, "op": self.op,
                "passed": bool(ok and np.isfinite(value))}


class Scenario:
    """A task and the controller built for it.

    Attributes:
        name: registry name.
        params: the model's frozen parameter dataclass.
        x0: ``[nx]`` initial state.
        steps: number of control steps.
        controller_factory: ``Scenario -> ctrl``; ``controller()`` calls it.
        reference: ``[steps + 1, nx]`` desired states or None.  The constructor
            also takes a zero-argument callable, called once when the reference
            is first read (for references that are planned).
        waypoints: ``[(time [s], desired state [nx]), ...]`` or None.
        description: one paragraph for the CLI and the report.
        criteria: success conditions evaluated on a Trajectory.
        disturbance_criteria: success conditions when the course disturbance is on.
        envelope: plant mismatches this controller is built to survive
            (``[{"mass": 1.2}, ...]``), each run on MuJoCo by the tests (with the
            course disturbance when ``envelope_disturbance``) and judged by
            :meth:`criteria_for`.
        envelope_criteria: success conditions on a mismatched plant, where the
            issue sets looser bounds than nominal (default: the same criteria).
        substeps_log: keep every physics step's state in the trajectory.
        extras: anything else a scenario family wants to expose (plans, options).
    """

    def __init__(self, name: str, params, x0, steps: int, controller_factory: Callable, *,
                 reference=None, waypoints=None, description: str = "", criteria=(),
                 disturbance_criteria=(), envelope=(), envelope_disturbance: bool = False,
                 substeps_log: bool = False, extras=None, envelope_criteria=()):
        self.name = name
        self.params = params
        self.x0 = np.asarray(x0, dtype=float)
        if self.x0.shape != (params.nx,):
            raise ValueError(f"scenario {name}: x0 must have shape ({params.nx},), got {self.x0.shape}")
        self.steps = int(steps)
        self.controller_factory = controller_factory
        self._reference_fn = reference if callable(reference) else None
        self._reference = None if reference is None or callable(reference) else np.asarray(reference, float)
        self.waypoints = waypoints
        self.description = description
        self.criteria = list(criteria)
        self.disturbance_criteria = list(disturbance_criteria)
        self.envelope = list(envelope)
        self.envelope_disturbance = envelope_disturbance
        self.substeps_log = substeps_log
        self.extras = dict(extras or {})
        self.envelope_criteria = list(envelope_criteria or self.extras.get("envelope_criteria", ()))

    @property
    def reference(self):
        if self._reference_fn is not None:
            self._reference = np.asarray(self._reference_fn(), dtype=float)
            self._reference_fn = None
        return self._reference

    def __repr__(self) -> str:
        return f"Scenario({self.name!r}, params={self.params.name!r}, steps={self.steps})"

    def controller(self):
        """A fresh controller ``ctrl(z, i) -> u``; any planning happens here."""
        return self.controller_factory(self)

    def criteria_for(self, traj, *, disturbance: bool | None = None) -> list:
        """The criteria that judge ``traj``.

        A run on a mismatched plant is judged by ``envelope_criteria`` when the
        scenario declares them (the issue's looser bounds inside the envelope),
        a run with the course disturbance by ``disturbance_criteria`` when
        declared, any other run by ``criteria``.
        """
        dist = traj.disturbance if disturbance is None else disturbance
        mismatched = bool(traj.mismatch) and bool(Mismatch.coerce(dict(traj.mismatch)).changed())
        if mismatched and self.envelope_criteria:
            return self.envelope_criteria
        if dist and self.disturbance_criteria:
            return self.disturbance_criteria
        return self.criteria

    def evaluate(self, traj, *, disturbance: bool | None = None) -> dict:
        """Evaluate the success criteria; returns ``{"passed": bool, "checks": [...]}``."""
        checks = [c.evaluate(traj) for c in self.criteria_for(traj, disturbance=disturbance)]
        passed = traj.ok and all(c["passed"] for c in checks)
        return {"passed": bool(passed), "status": traj.status, "checks": checks}


def scenario_names() -> list[str]:
    """Names of the scenarios that are available (their module exists)."""
    names = []
    for name, mod in SCENARIO_MODULES.items():
        if importlib.util.find_spec(f"quadsim.scenarios.{mod}") is not None:
            names.append(name)
    return names


def scenario(name: str) -> Scenario:
    """Build the scenario called ``name``; raises :class:`UnknownScenario` listing the valid names."""
    if not isinstance(name, str) or name not in SCENARIO_MODULES:
        raise UnknownScenario(str(name))
    modname = f"quadsim.scenarios.{SCENARIO_MODULES[name]}"
    if importlib.util.find_spec(modname) is None:
        raise UnknownScenario(name)
    return importlib.import_module(modname).build(name)
