"""Scenarios: the registry and one module per family, each with ``build(name) -> Scenario``.

``Scenario`` and ``Criterion`` live in :mod:`quadsim.scenarios.base`; a family
module imports them with ``from .base import Criterion, Scenario``.
"""

from .base import SCENARIO_MODULES, Criterion, Scenario, UnknownScenario, scenario, scenario_names

__all__ = ["SCENARIO_MODULES", "Criterion", "Scenario", "UnknownScenario", "scenario", "scenario_names"]
