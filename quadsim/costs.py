r"""Time-varying quadratic tracking costs, built from waypoints.

The cost of a state sequence ``z_0..z_N`` and control sequence ``u_0..u_{N-1}``::

    J = sum_{n=0}^{N-1} [ 1/2 (z_n - zr_n)' Q_n (z_n - zr_n) + 1/2 (u_n - ur_n)' R_n (u_n - ur_n) ]
        + 1/2 (z_N - zr_N)' Q_N (z_N - zr_N)

(seed 001's time-varying cost, seed 002's eq. (11)-(12)).  A waypoint
``(t, z_wp, w)`` puts the diagonal weight ``w`` on the state at step
``round(t / dt)`` with target ``z_wp`` (and overrides the running target
there); between waypoints a small running weight keeps the state near a
nominal path and the controls near a nominal control (hover).

The cost is exactly quadratic, so its second-order expansion about any
``(z, u)`` is itself: Hessians ``Q_n``, ``R_n`` and gradients
``q_n = Q_n (z_n - zr_n)``, ``r_n = R_n (u_n - ur_n)``, which
:func:`controllers.riccati.backward_pass` takes directly.  Nothing here is
specific to one drone: any ``nx``, ``nu``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

__all__ = ["QuadraticCost", "Waypoint", "waypoint_cost", "interpolate_nominal"]


@dataclass(frozen=True)
class QuadraticCost:
    """A time-varying quadratic cost (see the module docstring).

    Attributes:
        Q: ``[N + 1, nx, nx]`` state weights (``Q[N]`` is the terminal weight).
        z_ref: ``[N + 1, nx]`` state targets.
        R: ``[N, nu, nu]`` control weights (positive definite).
        u_ref: ``[N, nu]`` control targets [N].
    """

    Q: np.ndarray
    z_ref: np.ndarray
    R: np.ndarray
    u_ref: np.ndarray

    def __post_init__(self):
        N = len(self.R)
        nx, nu = self.z_ref.shape[-1], self.u_ref.shape[-1]
        for name, arr, shape in (("Q", self.Q, (N + 1, nx, nx)), ("z_ref", self.z_ref, (N + 1, nx)),
                                 ("R", self.R, (N, nu, nu)), ("u_ref", self.u_ref, (N, nu))):
            if np.shape(arr) != shape:
                raise ValueError(f"QuadraticCost.{name} must have shape {shape}, got {np.shape(arr)}")
            if not np.all(np.isfinite(arr)):
                raise ValueError(f"QuadraticCost.{name} must be finite")

    @property
    def N(self) -> int:
        """Number of control steps."""
        return len(self.R)

    def stage_costs(self, zs: np.ndarray, us: np.ndarray) -> np.ndarray:
        """``[N + 1]`` cost of each stage (the last one is the terminal cost)."""
        dz = zs - self.z_ref
        du = us - self.u_ref
        out = 0.5 * np.einsum("ni,nij,nj->n", dz, self.Q, dz)
        out[:-1] += 0.5 * np.einsum("ni,nij,nj->n", du, self.R, du)
        return out

    def value(self, zs: np.ndarray, us: np.ndarray) -> float:
        """``J(zs, us)`` for ``zs: [N + 1, nx]``, ``us: [N, nu]``."""
        dz = zs - self.z_ref
        du = us - self.u_ref
        return float(0.5 * (np.einsum("ni,nij,nj->", dz, self.Q, dz)
                            + np.einsum("ni,nij,nj->", du, self.R, du)))

    def tail(self, n: int) -> "QuadraticCost":
        """The cost of steps ``n..N`` alone (for re-planning from step ``n``)."""
        if not 0 <= n < self.N:
            raise ValueError(f"tail start must be in [0, {self.N}), got {n}")
        return QuadraticCost(Q=self.Q[n:], z_ref=self.z_ref[n:], R=self.R[n:], u_ref=self.u_ref[n:])

    def quadratize(self, zs: np.ndarray, us: np.ndarray):
        """Exact expansion about ``(zs, us)``: ``(Q [N,nx,nx], q [N,nx], R, r, Q_N, q_N)``."""
        q = np.einsum("nij,nj->ni", self.Q, zs - self.z_ref)
        r = np.einsum("nij,nj->ni", self.R, us - self.u_ref)
        return self.Q[:-1], q[:-1], self.R, r, self.Q[-1], q[-1]


@dataclass(frozen=True)
class Waypoint:
    """A state to be at a given time.

    Attributes:
        time: when [s].
        state: ``[nx]`` desired state (units of the state vector).
        weight: ``[nx]`` diagonal weight on ``state``'s error at that time
            (0 leaves a component free, e.g. the velocity at a fly-through point).
    """

    time: float
    state: np.ndarray
    weight: np.ndarray

    def __post_init__(self):
        object.__setattr__(self, "state", np.asarray(self.state, float))
        object.__setattr__(self, "weight", np.broadcast_to(np.asarray(self.weight, float),
                                                           self.state.shape).copy())
        if not np.isfinite(self.time) or self.time < 0:
            raise ValueError(f"Waypoint.time must be a finite time >= 0, got {self.time!r}")
        if np.any(self.weight < 0):
            raise ValueError("Waypoint.weight must be >= 0")


def interpolate_nominal(x0: np.ndarray, waypoints: Sequence[Waypoint], steps: int, dt: float,
                        *, components: Sequence[int] | None = None) -> np.ndarray:
    """``[steps + 1, nx]`` nominal path: ``x0`` then the waypoints, linear in time.

    Only ``components`` are interpolated (default: all); the others are 0
    (e.g. interpolate positions and angle, leave velocities at rest).
    """
    x0 = np.asarray(x0, float)
    nx = len(x0)
    times = np.concatenate([[0.0], [w.time for w in waypoints]])
    states = np.vstack([x0] + [w.state for w in waypoints])
    t = np.arange(steps + 1) * dt
    out = np.zeros((steps + 1, nx))
    for j in range(nx) if components is None else components:
        out[:, j] = np.interp(t, times, states[:, j])
    return out


def waypoint_cost(steps: int, dt: float, waypoints: Sequence[Waypoint], *, running_state_weight,
                  control_weight, u_nominal, z_nominal=None, terminal_weight=None) -> QuadraticCost:
    """Build the waypoint cost of the module docstring.

    Args:
        steps: N, number of control steps.
        dt: control period [s] (maps waypoint times to steps).
        waypoints: the waypoints; times in ``[0, N dt]``.
        running_state_weight: ``[nx]`` diagonal running weight towards ``z_nominal``.
        control_weight: ``[nu]`` diagonal (or ``[nu, nu]``) weight on ``u - u_nominal``.
        u_nominal: ``[nu]`` or ``[N, nu]`` nominal controls (e.g. the hover thrust).
        z_nominal: ``[nx]`` or ``[N + 1, nx]`` nominal states (default: zero).
        terminal_weight: ``[nx]`` extra diagonal weight at step N towards the
            nominal state there (default none; a waypoint at ``t = N dt`` is the
            usual way to specify the end).
    """
    u_nom = np.asarray(u_nominal, float)
    nu = u_nom.shape[-1]
    w_run = np.asarray(running_state_weight, float)
    nx = w_run.shape[-1]
    z_ref = np.zeros((steps + 1, nx)) if z_nominal is None else \
        np.broadcast_to(np.asarray(z_nominal, float), (steps + 1, nx)).copy()
    Qd = np.broadcast_to(w_run, (steps + 1, nx)).copy()
    Qd[-1] = 0.0 if terminal_weight is None else terminal_weight
    for wp in waypoints:
        n = int(round(wp.time / dt))
        if not 0 <= n <= steps:
            raise ValueError(f"waypoint at t = {wp.time} s is outside [0, {steps * dt}] s")
        # The waypoint's target replaces the nominal one where it is weighted;
        # the combined quadratic keeps its minimiser at the weighted mean.
        wsum = Qd[n] + wp.weight
        mix = np.divide(wp.weight, wsum, out=np.zeros(nx), where=wsum > 0)
        z_ref[n] = (1 - mix) * z_ref[n] + mix * wp.state
        Qd[n] = wsum
    Q = np.zeros((steps + 1, nx, nx))
    Q[:, np.arange(nx), np.arange(nx)] = Qd
    cw = np.asarray(control_weight, float)
    Rn = np.diag(cw) if cw.ndim == 1 else cw
    R = np.broadcast_to(Rn, (steps, nu, nu)).copy()
    u_ref = np.broadcast_to(u_nom, (steps, nu)).copy()
    return QuadraticCost(Q=Q, z_ref=z_ref, R=R, u_ref=u_ref)
