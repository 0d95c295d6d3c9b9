"""Integrators that wrap a continuous dynamics function into a discrete step.

``euler(f, dt)`` and ``rk4(f, dt)`` return ``step(x, u, p) -> x_next`` for a
dynamics function ``f(x, u, p) -> dx/dt`` that is batched over leading axes.
The seeds discretize with explicit Euler; RK4 is an option, never a silent
replacement.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

Dynamics = Callable[[np.ndarray, np.ndarray, object], np.ndarray]

__all__ = ["euler", "rk4", "INTEGRATORS", "make_step"]


def euler(f: Dynamics, dt: float):
    """Explicit Euler: ``x + dt f(x, u)``."""

    def step(x, u, p):
        return x + dt * f(x, u, p)

    return step


def rk4(f: Dynamics, dt: float):
    """Classical fourth-order Runge-Kutta with the control held over the step."""

    def step(x, u, p):
        k1 = f(x, u, p)
        k2 = f(x + 0.5 * dt * k1, u, p)
        k3 = f(x + 0.5 * dt * k2, u, p)
        k4 = f(x + dt * k3, u, p)
        return x + dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)

    return step


INTEGRATORS = {"euler": euler, "rk4": rk4}


def make_step(f: Dynamics, dt: float, method: str = "euler"):
    """Return the discrete step of ``f`` for the named integrator."""
    try:
        return INTEGRATORS[method](f, dt)
    except KeyError:
        raise ValueError(f"unknown integrator {method!r}; valid: {sorted(INTEGRATORS)}") from None
