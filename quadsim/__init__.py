"""quadsim: planar drones controlled on their analytic model, validated in MuJoCo.

The public API (DESIGN.md)::

    quadsim.scenario_names()
    sc = quadsim.scenario("ilqr_flip")
    traj = quadsim.simulate(sc, plant="mujoco", disturbance=False, mismatch=None, seed=0)
    quadsim.record(traj, "run.rrd"); quadsim.plots.plot_trajectory(traj, "run.png")

Submodules are imported lazily, so ``import quadsim.planar`` (what controllers
use) never imports MuJoCo.
"""

from __future__ import annotations

import importlib

__version__ = "0.1.0"

_LAZY = {
    "scenario": ("quadsim.scenarios", "scenario"),
    "scenario_names": ("quadsim.scenarios", "scenario_names"),
    "Scenario": ("quadsim.scenarios", "Scenario"),
    "UnknownScenario": ("quadsim.scenarios", "UnknownScenario"),
    "simulate": ("quadsim.sim", "simulate"),
    "SimulationError": ("quadsim.sim", "SimulationError"),
    "ControllerError": ("quadsim.sim", "ControllerError"),
    "Trajectory": ("quadsim.trajectory", "Trajectory"),
    "Mismatch": ("quadsim.mismatch", "Mismatch"),
    "record": ("quadsim.recording", "record"),
    "PlanarParams": ("quadsim.params", "PlanarParams"),
    "ChardonnayParams": ("quadsim.params", "ChardonnayParams"),
    "get_params": ("quadsim.params", "get_params"),
}

__all__ = sorted(_LAZY)


def __getattr__(name):
    if name in _LAZY:
        mod, attr = _LAZY[name]
        value = getattr(importlib.import_module(mod), attr)
        globals()[name] = value
        return value
    try:
        return importlib.import_module(f"quadsim.{name}")
    except ModuleNotFoundError:
        raise AttributeError(f"module 'quadsim' has no attribute {name!r}") from None
