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

__all__ = ["euler", "rk4", "INTEGRATORS", "make_step", "rollout", "step_jacobians"]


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


def rollout(step, x0, us, p) -> np.ndarray:
    """Apply ``step(x, u, p)`` along ``us: [N, m]`` from ``x0: [n]``; returns ``[N + 1, n]``."""
    us = np.asarray(us, float)
    xs = np.empty((len(us) + 1, len(x0)))
    xs[0] = x0
    for k, u in enumerate(us):
        xs[k + 1] = step(xs[k], u, p)
    return xs


def step_jacobians(f: Dynamics, jac, dt: float, x, u, p, method: str = "euler"):
    """Jacobians ``A = dF/dx``, ``B = dF/du`` of the discrete step of ``f``.

    ``jac(x, u, p) -> (df/dx [..., n, n], df/du [..., n, m])`` is the continuous
    Jacobian.  Euler is exact (``A = I + dt f_x``, ``B = dt f_u``); RK4 is
    differentiated through its four stages by the chain rule (each stage's
    state depends on ``x`` and ``u`` through the stages before it).
    """
    x = np.asarray(x, dtype=float)
    u = np.asarray(u, dtype=float)
    eye = np.eye(x.shape[-1])
    if method == "euler":
        fx, fu = jac(x, u, p)
        return eye + dt * fx, dt * fu
    if method != "rk4":
        raise ValueError(f"unknown integrator {method!r}; valid: {sorted(INTEGRATORS)}")
    k1 = f(x, u, p)
    x2 = x + 0.5 * dt * k1
    k2 = f(x2, u, p)
    x3 = x + 0.5 * dt * k2
    k3 = f(x3, u, p)
    x4 = x + dt * k3
    a1, b1 = jac(x, u, p)
    a2, b2 = jac(x2, u, p)
    a3, b3 = jac(x3, u, p)
    a4, b4 = jac(x4, u, p)
    dk2x = a2 @ (eye + 0.5 * dt * a1)
    dk2u = a2 @ (0.5 * dt * b1) + b2
    dk3x = a3 @ (eye + 0.5 * dt * dk2x)
    dk3u = a3 @ (0.5 * dt * dk2u) + b3
    dk4x = a4 @ (eye + dt * dk3x)
    dk4u = a4 @ (dt * dk3u) + b4
    A = eye + dt / 6.0 * (a1 + 2 * dk2x + 2 * dk3x + dk4x)
    B = dt / 6.0 * (b1 + 2 * dk2u + 2 * dk3u + dk4u)
    return A, B


def make_step(f: Dynamics, dt: float, method: str = "euler"):
    """Return the discrete step of ``f`` for the named integrator."""
    try:
        return INTEGRATORS[method](f, dt)
    except KeyError:
        raise ValueError(f"unknown integrator {method!r}; valid: {sorted(INTEGRATORS)}") from None
