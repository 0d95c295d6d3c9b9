"""Analytic model of the course's planar quadrotor (DESIGN.md, "Planar quadrotor").

State ``z = [x, vx, y, vy, theta, omega]``, control ``u = [u1, u2]`` (rotor
thrusts in [N]).  Continuous dynamics::

    x' = vx,   m vx' = -(u1 + u2) sin(theta),
    y' = vy,   m vy' =  (u1 + u2) cos(theta) - m g,
    theta' = omega,   I omega' = r (u1 - u2).

All functions are pure and batched over leading axes: ``z`` is ``[..., 6]``,
``u`` is ``[..., 2]``.
"""

from __future__ import annotations

import numpy as np

from . import integrators
from .integrators import make_step, step_jacobians
from .params import PlanarParams

__all__ = [
    "NX", "NU", "STATE_NAMES", "CONTROL_NAMES", "dynamics", "discrete_step",
    "rollout", "jacobians", "continuous_jacobians", "hover_thrust", "hover_control",
]

NX, NU = 6, 2
STATE_NAMES = ("x", "vx", "y", "vy", "theta", "omega")
CONTROL_NAMES = ("u1", "u2")
X, VX, Y, VY, TH, OM = range(6)


def dynamics(z: np.ndarray, u: np.ndarray, p: PlanarParams) -> np.ndarray:
    """Continuous dynamics ``dz/dt = f(z, u)``; shapes ``[..., 6], [..., 2] -> [..., 6]``."""
    z = np.asarray(z, dtype=float)
    u = np.asarray(u, dtype=float)
    total = u[..., 0] + u[..., 1]
    th = z[..., TH]
    out = np.empty(np.broadcast_shapes(z.shape, u.shape[:-1] + (NX,)))
    out[..., X] = z[..., VX]
    out[..., VX] = -total * np.sin(th) / p.mass
    out[..., Y] = z[..., VY]
    out[..., VY] = total * np.cos(th) / p.mass - p.gravity
    out[..., TH] = z[..., OM]
    out[..., OM] = p.arm * (u[..., 0] - u[..., 1]) / p.inertia
    return out


def discrete_step(z, u, p: PlanarParams, method: str = "euler"):
    """One control period ``dt`` with the control held: ``z_{n+1} = F(z_n, u_n)``."""
    return make_step(dynamics, p.dt, method)(np.asarray(z, float), np.asarray(u, float), p)


def rollout(z0, us, p: PlanarParams, method: str = "euler") -> np.ndarray:
    """Roll out ``us: [N, 2]`` from ``z0: [6]``; returns ``[N + 1, 6]``."""
    return integrators.rollout(make_step(dynamics, p.dt, method), np.asarray(z0, float), us, p)


def continuous_jacobians(z, u, p: PlanarParams):
    """``df/dz: [..., 6, 6]`` and ``df/du: [..., 6, 2]`` of the continuous dynamics."""
    z = np.asarray(z, dtype=float)
    u = np.asarray(u, dtype=float)
    batch = np.broadcast_shapes(z.shape[:-1], u.shape[:-1])
    total = u[..., 0] + u[..., 1]
    s, c = np.sin(z[..., TH]), np.cos(z[..., TH])
    fz = np.zeros(batch + (NX, NX))
    fu = np.zeros(batch + (NX, NU))
    fz[..., X, VX] = 1.0
    fz[..., Y, VY] = 1.0
    fz[..., TH, OM] = 1.0
    fz[..., VX, TH] = -total * c / p.mass
    fz[..., VY, TH] = -total * s / p.mass
    fu[..., VX, :] = (-s / p.mass)[..., None]
    fu[..., VY, :] = (c / p.mass)[..., None]
    fu[..., OM, 0] = p.arm / p.inertia
    fu[..., OM, 1] = -p.arm / p.inertia
    return fz, fu


def jacobians(z, u, p: PlanarParams, method: str = "euler"):
    """Jacobians ``A = dF/dz: [..., 6, 6]``, ``B = dF/du: [..., 6, 2]`` of the discrete step.

    Euler is exact (``A = I + dt fz``, ``B = dt fu``); RK4 is differentiated
    through its four stages by the chain rule.
    """
    return step_jacobians(dynamics, continuous_jacobians, p.dt, z, u, p, method)


def hover_thrust(p: PlanarParams) -> float:
    """Thrust per rotor that holds the drone at rest: ``m g / 2`` in [N]."""
    return p.mass * p.gravity / 2.0


def hover_control(p: PlanarParams) -> np.ndarray:
    """``u* = (m g / 2, m g / 2)``."""
    return np.full(NU, hover_thrust(p))


KICK_INDICES = (VX, VY, OM)


def model_plant_step(z, u, p: PlanarParams, mismatch, *, method: str = "euler"):
    """The analytic plant's step with the plant-side mismatch applied to a parameter copy."""
    pp = p.replace(mass=p.mass * mismatch.mass, inertia=p.inertia * mismatch.inertia,
                   arm=p.arm * mismatch.arm)
    return discrete_step(z, u, pp, method)
