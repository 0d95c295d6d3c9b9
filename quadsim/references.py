r"""Reference trajectories for the planar quadrotor from a smooth planar curve.

Differential flatness (DESIGN.md's model): the planar quadrotor is flat in its
position ``(x, y)``.  For a curve with derivatives ``p, p', p'', p''', p''''``
(``a = p''``, jerk ``j``, snap ``s``) the thrust vector is
``m (a_x, a_y + g) = T (-sin theta, cos theta)``, so::

    T     = m |(a_x, a_y + g)|,          theta = atan2(-a_x, a_y + g),
    omega = theta' = N / D,              N = a_x j_y - (a_y + g) j_x,  D = a_x^2 + (a_y + g)^2,
    alpha = omega' = (N' D - N D') / D^2, N' = a_x s_y - (a_y + g) s_x,  D' = 2 (a_x j_x + (a_y + g) j_y),
    u1 + u2 = T,   r (u1 - u2) = I alpha.

These states and thrusts satisfy the continuous dynamics exactly, so they are
the linearization points and feedforward of a tracker (``theta`` is unwrapped
continuously along the curve; ``D > 0`` requires the curve never to ask for
``a_y = -g`` with ``a_x = 0``, i.e. free fall).

The seeds' *naive* reference keeps the curve's position and velocity but holds
``theta`` at a chosen constant, ``omega = 0`` and the hover thrust: it is not
dynamically consistent (the drone cannot follow it exactly) and is kept so the
two can be compared (``tvlqr_circle_pi4`` shows why ``theta = pi/4`` cannot be
held).

A *curve* here is any callable ``curve(t) -> [5, len(t), 2]`` returning the
position and its first four time derivatives at the times ``t`` [s].
:func:`circle` and :func:`spline_curve` (any sampled smooth path) build one.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from .params import PlanarParams

__all__ = ["Reference", "circle", "spline_curve", "flat_states", "flat_reference",
           "naive_reference", "Curve"]

Curve = Callable[[np.ndarray], np.ndarray]


@dataclass(frozen=True)
class Reference:
    """A time-indexed reference at the control steps.

    Attributes:
        times: ``[N + 1]`` [s].
        states: ``[N + 1, 6]`` desired states ``[x, vx, y, vy, theta, omega]``.
        controls: ``[N + 1, 2]`` feedforward thrusts [N] (the last one repeats for the terminal step).
        kind: ``"flat"`` or ``"naive"``.
    """

    times: np.ndarray
    states: np.ndarray
    controls: np.ndarray
    kind: str

    @property
    def steps(self) -> int:
        return len(self.times) - 1


def circle(radius: float = 1.0, period: float = 10.0, center=(0.0, 0.0), phase: float = 0.0,
           *, anticlockwise: bool = True) -> Curve:
    """Uniform circle ``c + R (cos(w t + phase), sin(w t + phase))``, ``w = +-2 pi / period``."""
    w = (1.0 if anticlockwise else -1.0) * 2.0 * np.pi / period
    c = np.asarray(center, float)

    def curve(t):
        t = np.atleast_1d(np.asarray(t, float))
        ph = w * t + phase
        out = np.empty((5,) + t.shape + (2,))
        for k in range(5):
            # d^k/dt^k cos(ph) = w^k cos(ph + k pi/2), likewise sin.
            out[k, ..., 0] = radius * w**k * np.cos(ph + k * np.pi / 2)
            out[k, ..., 1] = radius * w**k * np.sin(ph + k * np.pi / 2)
        out[0] += c
        return out

    return curve


def spline_curve(t_samples, xy_samples, *, k: int = 7) -> Curve:
    """A curve through sampled points ``[M, 2]`` at times ``[M]`` (B-spline of degree ``k``).

    ``k >= 5`` keeps the snap (the fourth derivative) continuous, which the
    flat map needs for a continuous angular acceleration.
    """
    from scipy.interpolate import make_interp_spline

    if k < 5:
        raise ValueError(f"spline_curve: degree k must be >= 5 for a continuous snap, got {k}")
    spl = make_interp_spline(np.asarray(t_samples, float), np.asarray(xy_samples, float), k=k)

    def curve(t):
        t = np.atleast_1d(np.asarray(t, float))
        return np.stack([spl(t, nu=n) for n in range(5)])

    return curve


def flat_states(derivs, p: PlanarParams):
    """States and thrusts from position derivatives.

    Args:
        derivs: ``[5, ..., 2]`` position, velocity, acceleration, jerk and snap.
        p: parameters (mass, inertia, arm, gravity).

    Returns ``(z [..., 6], u [..., 2])``; ``theta`` is continuous along a
    leading time axis (unwrapped), starting in ``(-pi, pi]``.
    """
    d = np.asarray(derivs, float)
    pos, vel, acc, jerk, snap = d
    ax, ay = acc[..., 0], acc[..., 1] + p.gravity
    jx, jy = jerk[..., 0], jerk[..., 1]
    sx, sy = snap[..., 0], snap[..., 1]
    D = ax**2 + ay**2
    if np.any(D <= 0):
        raise ValueError("flat_states: the curve asks for free fall (a = -g): thrust direction undefined")
    theta = np.arctan2(-ax, ay)
    if theta.ndim >= 1 and theta.shape[0] > 1:
        theta = np.unwrap(theta, axis=0)
    N = ax * jy - ay * jx
    omega = N / D
    dN = ax * sy - ay * sx
    dD = 2.0 * (ax * jx + ay * jy)
    alpha = (dN * D - N * dD) / D**2
    T = p.mass * np.sqrt(D)
    diff = p.inertia * alpha / p.arm
    z = np.stack([pos[..., 0], vel[..., 0], pos[..., 1], vel[..., 1], theta, omega], axis=-1)
    u = np.stack([0.5 * (T + diff), 0.5 * (T - diff)], axis=-1)
    return z, u


def flat_reference(curve: Curve, p: PlanarParams, steps: int, *, t0: float = 0.0) -> Reference:
    """The dynamically consistent reference of ``curve`` at ``t0 + n dt``, ``n = 0..steps``."""
    t = t0 + np.arange(steps + 1) * p.dt
    z, u = flat_states(curve(t), p)
    return Reference(times=t, states=z, controls=u, kind="flat")


def naive_reference(curve: Curve, p: PlanarParams, steps: int, *, theta: float = 0.0,
                    t0: float = 0.0) -> Reference:
    """The seeds' reference: the curve's position and velocity, ``theta`` held, hover thrust."""
    t = t0 + np.arange(steps + 1) * p.dt
    d = curve(t)
    z = np.zeros((steps + 1, 6))
    z[:, 0], z[:, 1] = d[0, :, 0], d[1, :, 0]
    z[:, 2], z[:, 3] = d[0, :, 1], d[1, :, 1]
    z[:, 4] = theta
    u = np.full((steps + 1, 2), p.mass * p.gravity / 2.0)
    return Reference(times=t, states=z, controls=u, kind="naive")
