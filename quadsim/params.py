"""Frozen, validated parameter sets of the two drones (DESIGN.md, "Parameter sets").

A parameter set belongs to a *model*: the analytic model and every controller
designed on it use it unchanged.  A plant may differ from it only through an
explicit :class:`quadsim.mismatch.Mismatch`.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import asdict, dataclass, fields

__all__ = ["PlanarParams", "ChardonnayParams", "PARAMETER_SETS", "get_params"]


def _check_positive(obj, names):
    for name in names:
        value = getattr(obj, name)
        if not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
            raise ValueError(f"{type(obj).__name__}.{name} must be a finite number > 0, got {value!r}")


def _check_range(obj):
    for name in ("u_min", "u_max"):
        value = getattr(obj, name)
        if not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ValueError(f"{type(obj).__name__}.{name} must be finite, got {value!r}")
    if not obj.u_min < obj.u_max:
        raise ValueError(
            f"{type(obj).__name__}.u_min must be < u_max, got u_min={obj.u_min!r}, u_max={obj.u_max!r}"
        )


@dataclass(frozen=True)
class PlanarParams:
    """The course's planar quadrotor.

    Attributes:
        mass: body mass m in [kg].
        inertia: pitch moment of inertia I in [kg m^2].
        arm: distance r from the centre of mass to each rotor in [m].
        gravity: gravitational acceleration g in [m/s^2].
        dt: control period (discretization step) in [s].
        u_min: lower thrust limit per rotor in [N].
        u_max: upper thrust limit per rotor in [N].
        name: the parameter set's name (informational).
    """

    mass: float
    inertia: float
    arm: float
    gravity: float = 9.81
    dt: float = 0.01
    u_min: float = 0.0
    u_max: float = 10.0
    name: str = "custom"

    kind = "planar"
    nx = 6
    nu = 2

    def __post_init__(self):
        _check_positive(self, ("mass", "inertia", "arm", "gravity", "dt"))
        _check_range(self)

    @property
    def hover_thrust(self) -> float:
        """Thrust per rotor at hover, m g / 2 in [N]."""
        return self.mass * self.gravity / 2.0

    def as_dict(self) -> dict:
        return asdict(self)

    def replace(self, **changes) -> "PlanarParams":
        """A copy with ``changes`` applied (validated again)."""
        unknown = set(changes) - {f.name for f in fields(self)}
        if unknown:
            raise ValueError(f"unknown parameter(s) {sorted(unknown)} for {type(self).__name__}")
        # dataclasses.replace, not asdict: controllers call this per step (no deep copies)
        return dataclasses.replace(self, **changes)


@dataclass(frozen=True)
class ChardonnayParams:
    """The cup-carrying "Flying Chardonnay" drone (seed 003, North-Down frame).

    Attributes:
        md: drone mass in [kg].
        mc: cup mass (a point mass at the rod's end) in [kg].
        l: rod length from the drone's centre of mass to the cup in [m].
        ld: distance from the centre of mass to each rotor in [m].
        J: drone pitch moment of inertia in [kg m^2].
        CD: linear drag coefficient on the drone in [N s/m].
        g: gravitational acceleration in [m/s^2].
        dt: control period in [s].
        u_min: lower thrust limit per rotor in [N].
        u_max: upper thrust limit per rotor in [N].
        name: the parameter set's name (informational).
    """

    md: float = 1.0
    mc: float = 1.0
    l: float = 1.0
    ld: float = 1.0
    J: float = 1.0
    CD: float = 0.01
    g: float = 10.0
    dt: float = 0.02
    u_min: float = 0.0
    u_max: float = 80.0
    name: str = "chardonnay2021"

    kind = "chardonnay"
    nx = 8
    nu = 2

    def __post_init__(self):
        _check_positive(self, ("md", "mc", "l", "ld", "J", "g", "dt"))
        if not isinstance(self.CD, (int, float)) or not math.isfinite(self.CD) or self.CD < 0:
            raise ValueError(f"ChardonnayParams.CD must be a finite number >= 0, got {self.CD!r}")
        _check_range(self)

    @property
    def hover_thrust(self) -> float:
        """Thrust per rotor at hover, (md + mc) g / 2 in [N]."""
        return (self.md + self.mc) * self.g / 2.0

    def as_dict(self) -> dict:
        return asdict(self)

    replace = PlanarParams.replace


PARAMETER_SETS = {
    "ilqr2022": PlanarParams(mass=0.6, inertia=0.15, arm=0.2, gravity=9.81, dt=0.01,
                             u_min=0.0, u_max=10.0, name="ilqr2022"),
    "sqp2024": PlanarParams(mass=0.5, inertia=0.1, arm=0.15, gravity=9.81, dt=0.04,
                            u_min=0.0, u_max=10.0, name="sqp2024"),
    "chardonnay2021": ChardonnayParams(),
}


def get_params(name: str):
    """Return the frozen parameter set called ``name``."""
    try:
        return PARAMETER_SETS[name]
    except KeyError:
        raise ValueError(f"unknown parameter set {name!r}; valid: {sorted(PARAMETER_SETS)}") from None
