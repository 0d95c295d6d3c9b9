r"""Infinite-horizon discrete LQR and the saturation-aware hover regulator.

Gain (seed 001, Part 2.3): for ``dz_{n+1} = A dz_n + B du_n`` and the cost
``sum 1/2 dz'Q dz + 1/2 du'R du`` (+ optional cross term ``du'S dz``), iterate
the Riccati map to its fixed point::

    P <- Q + A'PA - (S + B'PA)'(R + B'PB)^{-1}(S + B'PA),
    K  = -(R + B'PB)^{-1}(S + B'PA),        du = K dz.

The iteration is the stationary limit of the finite-horizon recursion, so it
is computed with the one shared backward pass
(:func:`controllers.riccati.backward_pass`) applied to blocks of identical
stages until ``P`` stops changing.  :func:`dlqr` is checked against
``scipy.linalg.solve_discrete_are`` and the scalar closed form in the tests.

Controller (:class:`LQRController`)::

    e = sat(z - z*)            (theta wrapped to (-pi, pi], then clipped per component)
    [T, tau] = w* + M K e      (M u = [u1 + u2, r (u1 - u2)]: collective thrust, torque)
    tau rewritten as g_w (omega_e - sat(omega_d)), omega_d from sat(theta_d)   (nested saturations)
    T <- T cos(theta*) / cos(theta)          (tilt gain schedule)
    u = allocate(T, tau)       (weighted least squares inside [u_min, u_max])

Why each piece (the course disturbance kicks vx, vy by up to 1 m/s and omega
by up to 1 rad/s every second, errors far outside the hover linearization;
``docs/lqr.md`` has the measurements):

* *Nested saturations* (Teel): the torque row of the LQR gain is, exactly,
  a cascade position -> desired tilt -> desired rate -> torque.  Saturating
  the desired tilt and rate changes nothing near hover and stops the
  integrator chain ``x -> vx -> theta -> omega`` from winding up when the
  torque saturates: without them, position weights above the seeds' make the
  drone diverge under the kicks (the issue's observation).
* *Weighted allocation*: with both rotors in [u_min, u_max] the torque and
  the collective thrust compete.  Clipping each rotor (the seeds' way)
  silently changes the torque; strict attitude priority keeps the torque but
  then max torque forces ``T = u_max`` and a drone kicked upwards climbs
  further.  The box-constrained least squares ``(s - s*)^2 + w (d - d*)^2``
  (``s``, ``d`` the rotor mean and half-difference) interpolates; ``w ~ 4``
  was best in the sweeps.
* *Error saturation* bounds what the position feedback can ask for.
* *Tilt gain scheduling*: at tilt ``theta`` the vertical input gain of the
  collective thrust is ``cos(theta)/m`` instead of ``1/m``; dividing ``T`` by
  ``cos(theta)`` (bounded) keeps the vertical closed loop the one designed at
  hover, so a tilted drone does not sink while it brakes horizontally.
* *Integral action* (LQI): the height error's integral appended to the state
  and weighted in the same Riccati design, with conditional integration
  (frozen while a rotor is at its bound) as anti-windup.  It removes the
  offset a mass mismatch causes (the model's hover thrust is wrong).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from quadsim.params import PlanarParams
from quadsim.planar import NU, NX, TH, hover_control, jacobians

from .riccati import backward_pass

__all__ = ["LQRGain", "dlqr", "wrench_matrix", "allocate_attitude_priority", "allocate_clip", "allocate_weighted",
           "lqr_control", "LQRController", "hover_lqr", "integral_augmented"]


@dataclass(frozen=True)
class LQRGain:
    """Stationary LQR solution.

    Attributes:
        K: ``[nu, nx]`` gain, ``du = K dz``.
        P: ``[nx, nx]`` cost-to-go Hessian (``1/2 dz'P dz``).
        iterations: Riccati iterations used.
        residual: max-abs change of ``P`` over the last iteration.
        converged: ``residual <= tol * max(1, |P|)``.
        closed_loop_eigs: eigenvalues of ``A + B K`` (all inside the unit circle when stabilizing).
    """

    K: np.ndarray
    P: np.ndarray
    iterations: int
    residual: float
    converged: bool
    closed_loop_eigs: np.ndarray

    @property
    def spectral_radius(self) -> float:
        return float(np.max(np.abs(self.closed_loop_eigs)))


def dlqr(A, B, Q, R, *, S=None, tol: float = 1e-11, max_iter: int = 200_000,
         block: int = 10) -> LQRGain:
    """Infinite-horizon discrete LQR by Riccati iteration from ``P = Q``.

    Args:
        A: ``[nx, nx]``; B: ``[nx, nu]``; Q: ``[nx, nx]`` (>= 0); R: ``[nu, nu]`` (> 0).
        S: ``[nu, nx]`` cross weight (default zero).
        tol: relative convergence tolerance on ``P`` between iterations.
        max_iter: iteration budget; raises ``RuntimeError`` when exceeded.
        block: stages per call of the shared backward pass (short, see below).
    """
    A = np.atleast_2d(np.asarray(A, float))
    B = np.asarray(B, float).reshape(A.shape[0], -1)
    Q = np.atleast_2d(np.asarray(Q, float))
    R = np.atleast_2d(np.asarray(R, float))
    nx, nu = B.shape
    if A.shape != (nx, nx) or Q.shape != (nx, nx) or R.shape != (nu, nu):
        raise ValueError(f"dlqr: shapes A {A.shape}, B {B.shape}, Q {Q.shape}, R {R.shape} do not agree")
    if np.any(np.linalg.eigvalsh(0.5 * (R + R.T)) <= 0):
        raise ValueError("dlqr: R must be positive definite")
    stack = lambda M: np.broadcast_to(M, (block,) + M.shape)  # noqa: E731
    As, Bs, Qs, Rs = stack(A), stack(B), stack(Q), stack(R)
    Ss = None if S is None else stack(np.asarray(S, float).reshape(nu, nx))
    zq, zr = np.zeros((block, nx)), np.zeros((block, nu))
    P = Q.copy()
    it = 0
    residual = np.inf
    while it < max_iter:
        with np.errstate(over="ignore", invalid="ignore"):
            try:
                res = backward_pass(As, Bs, Qs, zq, Rs, zr, P, np.zeros(nx), S=Ss)
            except np.linalg.LinAlgError:
                res = None
        if res is None or not np.all(np.isfinite(res.P[0])):
            raise RuntimeError(f"dlqr: Riccati iteration diverged after {it} iterations; "
                               "is (A, B) stabilizable and (A, Q) detectable?")
        # res.P[0] is P after `block` iterations, res.P[1] after `block - 1`.
        residual = float(np.max(np.abs(res.P[0] - res.P[1])))
        # Re-symmetrize between blocks: roundoff asymmetry in P grows like
        # |A|^2 per stage while the iterate is not yet stabilizing.
        P, K = 0.5 * (res.P[0] + res.P[0].T), res.K[0]
        it += block
        if residual <= tol * max(1.0, float(np.max(np.abs(P)))):
            break
    else:
        raise RuntimeError(f"dlqr: Riccati iteration did not converge in {max_iter} iterations "
                           f"(residual {residual:.3g}); is (A, B) stabilizable and (A, Q) detectable?")
    # K from the converged P (one more stage), so K and P are consistent.
    K = -np.linalg.solve(R + B.T @ P @ B, (0 if S is None else np.asarray(S, float)) + B.T @ P @ A)
    eigs = np.linalg.eigvals(A + B @ K)
    return LQRGain(K=K, P=P, iterations=it, residual=residual, converged=True, closed_loop_eigs=eigs)


def wrench_matrix(p: PlanarParams) -> np.ndarray:
    """``M: [2, 2]`` with ``[T, tau] = M u``: collective thrust [N] and torque [N m]."""
    return np.array([[1.0, 1.0], [p.arm, -p.arm]])


def allocate_attitude_priority(T, tau, p: PlanarParams) -> np.ndarray:
    """Rotor thrusts ``[..., 2]`` inside ``[u_min, u_max]`` for a wrench, torque first.

    With mean ``s = T/2`` and half-difference ``d = tau/(2 r)`` (``u = s +- d``):
    ``d`` is clipped to what the range allows at all, then ``s`` to
    ``[u_min + |d|, u_max - |d|]``, so the torque is exact whenever it is
    feasible and only the collective thrust gives way.
    """
    T = np.asarray(T, float)
    tau = np.asarray(tau, float)
    half_range = 0.5 * (p.u_max - p.u_min)
    d = np.clip(tau / (2.0 * p.arm), -half_range, half_range)
    s = np.clip(0.5 * T, p.u_min + np.abs(d), p.u_max - np.abs(d))
    return np.stack([s + d, s - d], axis=-1)


def allocate_weighted(T, tau, p: PlanarParams, torque_weight: float) -> np.ndarray:
    """Rotor thrusts ``[..., 2]`` in ``[u_min, u_max]`` closest to a wrench in a weighted sense.

    Minimizes ``(s - s*)^2 + torque_weight (d - d*)^2`` over the box, with
    ``s = (u1 + u2)/2``, ``d = (u1 - u2)/2`` (the requested ``s* = T/2``,
    ``d* = tau/(2 r)``).  A convex QP in two variables: its minimizer is the
    unconstrained one when feasible, else the best of the four edge minimizers
    (each a clipped 1-D minimization), which is what is enumerated here,
    batched.  ``torque_weight -> inf`` is attitude priority; 1 is plain least
    squares in rotor space.
    """
    s_des = 0.5 * np.asarray(T, float)
    d_des = np.asarray(tau, float) / (2.0 * p.arm)
    lo, hi, rho = p.u_min, p.u_max, float(torque_weight)
    cands = [np.stack([s_des + d_des, s_des - d_des], axis=-1)]
    for bound in (lo, hi):
        # u1 = bound: s + d = bound, minimize over d; then u2 = bound - 2 d.
        d = (bound - s_des + rho * d_des) / (1.0 + rho)
        u2 = np.clip(bound - 2.0 * d, lo, hi)
        cands.append(np.stack([np.full_like(u2, bound), u2], axis=-1))
        # u2 = bound: s - d = bound, minimize over d; then u1 = bound + 2 d.
        d = (s_des - bound + rho * d_des) / (1.0 + rho)
        u1 = np.clip(bound + 2.0 * d, lo, hi)
        cands.append(np.stack([u1, np.full_like(u1, bound)], axis=-1))
    U = np.stack(cands, axis=0)                                   # [5, ..., 2]
    s, d = 0.5 * (U[..., 0] + U[..., 1]), 0.5 * (U[..., 0] - U[..., 1])
    cost = (s - s_des) ** 2 + rho * (d - d_des) ** 2
    feasible = np.all((U >= lo - 1e-12) & (U <= hi + 1e-12), axis=-1)
    cost = np.where(feasible, cost, np.inf)
    best = np.argmin(cost, axis=0)
    return np.take_along_axis(U, best[None, ..., None], axis=0)[0]


def allocate_clip(T, tau, p: PlanarParams) -> np.ndarray:
    """Naive allocation: solve ``M u = w`` and clip each rotor (the seeds' behaviour)."""
    T = np.asarray(T, float)
    d = np.asarray(tau, float) / (2.0 * p.arm)
    return np.clip(np.stack([0.5 * T + d, 0.5 * T - d], axis=-1), p.u_min, p.u_max)


def state_error(z, z_ref) -> np.ndarray:
    """``z - z_ref`` with the angle error wrapped to ``(-pi, pi]``; ``[..., 6]``."""
    e = np.asarray(z, float) - np.asarray(z_ref, float)
    e[..., TH] = -np.remainder(-e[..., TH] + np.pi, 2.0 * np.pi) + np.pi
    return e


def lqr_control(z, z_ref, u_ref, K, p: PlanarParams, *, error_limit=None,
                allocation: str = "attitude_priority", tilt_schedule: bool = True,
                max_tilt_gain: float = 2.0, tilt_limit: float | None = None,
                rate_limit: float | None = None, torque_weight: float = 10.0,
                extra=None) -> np.ndarray:
    """Batched LQR law with error saturation, nested attitude saturation and allocation.

    Args:
        z: ``[..., 6]`` states; z_ref: ``[..., 6]``; u_ref: ``[..., 2]`` operating point.
        K: ``[2, 6]`` gain (``du = K e``).
        error_limit: ``[6]`` per-component bound on ``|e|`` (inf: none); None: no saturation.
        allocation: ``"weighted"``, ``"attitude_priority"`` or ``"clip"``.
        tilt_schedule: scale ``T`` by ``cos(theta*)/cos(theta)`` (at most ``max_tilt_gain``).
        tilt_limit: bound [rad] on the tilt the torque row asks for (nested saturation).
        rate_limit: bound [rad/s] on the angular rate the torque row asks for.
        torque_weight: weight of the torque in the ``"weighted"`` allocation.
        extra: ``[..., 2]`` additional ``du`` (integral action), added before allocation.

    The torque row ``tau = g.e`` of ``M K`` is rewritten, exactly, as
    ``tau = g_w (omega_e - omega_d)``, ``omega_d = -(g_th / g_w)(theta_e - theta_d)``,
    ``theta_d = -(g.e - g_th theta_e - g_w omega_e) / g_th``; ``theta_d`` and
    ``omega_d`` are then saturated (Teel's nested saturations), which changes
    nothing near the operating point and keeps the integrator chain
    ``x -> theta -> omega`` from winding up when the torque saturates.

    Returns ``[..., 2]`` thrusts in ``[u_min, u_max]``.
    """
    e = state_error(z, z_ref)
    if error_limit is not None:
        lim = np.asarray(error_limit, float)
        e = np.clip(e, -lim, lim)
    G = wrench_matrix(p) @ np.asarray(K, float)           # [T, tau] = w* + G e
    w0 = np.asarray(u_ref, float) @ wrench_matrix(p).T
    # Integral action is an outer-loop demand like the position error: its
    # torque goes through the nested saturations too.
    w_extra = 0.0 if extra is None else np.asarray(extra, float) @ wrench_matrix(p).T
    T = w0[..., 0] + e @ G[0] + (0.0 if extra is None else w_extra[..., 0])
    tau_extra = 0.0 if extra is None else w_extra[..., 1]
    g = G[1]
    if (tilt_limit is None and rate_limit is None) or abs(g[TH]) < 1e-9 or abs(g[TH + 1]) < 1e-9:
        # No nested saturation asked for, or a gain without an attitude loop to nest.
        tau = w0[..., 1] + e @ g + tau_extra
    else:
        g_th, g_w = g[TH], g[TH + 1]
        outer = e @ g - g_th * e[..., TH] - g_w * e[..., TH + 1] + tau_extra
        theta_d = -outer / g_th
        if tilt_limit is not None:
            theta_d = np.clip(theta_d, -tilt_limit, tilt_limit)
        omega_d = -(g_th / g_w) * (e[..., TH] - theta_d)
        if rate_limit is not None:
            omega_d = np.clip(omega_d, -rate_limit, rate_limit)
        tau = w0[..., 1] + g_w * (e[..., TH + 1] - omega_d)
    if tilt_schedule:
        th = np.asarray(z, float)[..., TH]
        th_ref = np.asarray(z_ref, float)[..., TH]
        cos_now = np.maximum(np.cos(th), 1.0 / max_tilt_gain)
        T = T * np.clip(np.cos(th_ref) / cos_now, 0.0, max_tilt_gain)
    if allocation == "attitude_priority":
        return allocate_attitude_priority(T, tau, p)
    if allocation == "clip":
        return allocate_clip(T, tau, p)
    if allocation == "weighted":
        return allocate_weighted(T, tau, p, torque_weight)
    raise ValueError(f"unknown allocation {allocation!r}; valid: ['attitude_priority', 'clip', 'weighted']")


def integral_augmented(A, B, idx, dt):
    """Augment ``dz' = A dz + B du`` with ``eta_{n+1} = eta_n + dt dz_n[idx]``.

    Returns ``(A_aug [nx+m, nx+m], B_aug [nx+m, nu])``, state ``[dz, eta]``.
    """
    nx, nu = B.shape
    m = len(idx)
    Aa = np.zeros((nx + m, nx + m))
    Aa[:nx, :nx] = A
    Aa[nx:, nx:] = np.eye(m)
    Aa[nx + np.arange(m), np.asarray(idx)] = dt
    Ba = np.zeros((nx + m, nu))
    Ba[:nx] = B
    return Aa, Ba


class LQRController:
    """``ctrl(z, i) -> u``: LQR about ``(z*, u*)`` with the saturation handling above.

    Args:
        p: model parameters.
        K: ``[2, 6]`` state gain; Ki: ``[2, m]`` integral gain on ``z[integral_idx] - z*``.
        z_ref: ``[6]``; u_ref: ``[2]``.
        error_limit, allocation, tilt_schedule, tilt_limit, rate_limit, torque_weight:
            the saturation handling of :func:`lqr_control`.
        integral_limit: bound on each integral state [m s].

    ``info`` holds, per call, ``saturated`` (1 when a rotor is at a bound, i.e. the
    linear law is not applied) and the integral states.
    """

    def __init__(self, p: PlanarParams, K, z_ref=None, u_ref=None, *, Ki=None, integral_idx=(),
                 error_limit=None, allocation: str = "attitude_priority", tilt_schedule: bool = True,
                 integral_limit: float = 0.5, tilt_limit: float | None = None,
                 rate_limit: float | None = None, torque_weight: float = 10.0):
        self.p = p
        self.K = np.asarray(K, float)
        self.z_ref = np.zeros(NX) if z_ref is None else np.asarray(z_ref, float)
        self.u_ref = hover_control(p) if u_ref is None else np.asarray(u_ref, float)
        self.Ki = None if Ki is None else np.asarray(Ki, float)
        self.integral_idx = tuple(integral_idx)
        self.error_limit = None if error_limit is None else np.asarray(error_limit, float)
        self.allocation = allocation
        self.tilt_schedule = tilt_schedule
        self.integral_limit = float(integral_limit)
        self.tilt_limit = tilt_limit
        self.rate_limit = rate_limit
        self.torque_weight = torque_weight
        self.eta = np.zeros(len(self.integral_idx))
        self.info: dict = {}

    def reset(self):
        self.eta = np.zeros(len(self.integral_idx))

    def __call__(self, z, i):
        """Thrusts ``[..., 2]`` for states ``[..., 6]`` (a batch keeps one integral per row)."""
        z = np.asarray(z, float)
        if self.eta.shape[:-1] != z.shape[:-1]:
            self.eta = np.zeros(z.shape[:-1] + (len(self.integral_idx),))
        bad = ~np.all(np.isfinite(z), axis=-1)
        if np.any(bad):
            # A state we cannot use: command the (feasible) operating point for it.
            z = np.where(bad[..., None], self.z_ref, z)
        extra = None if self.Ki is None else self.eta @ self.Ki.T
        u = lqr_control(z, self.z_ref, self.u_ref, self.K, self.p, allocation=self.allocation,
                        extra=extra, error_limit=self.error_limit, tilt_schedule=self.tilt_schedule,
                        tilt_limit=self.tilt_limit, rate_limit=self.rate_limit,
                        torque_weight=self.torque_weight)
        # A rotor at its bound means the linear law is not being applied.
        saturated = np.any((u <= self.p.u_min + 1e-9) | (u >= self.p.u_max - 1e-9), axis=-1)
        if self.integral_idx:
            # Conditional integration (anti-windup): only while the command is feasible.
            err = z[..., list(self.integral_idx)] - self.z_ref[list(self.integral_idx)]
            grow = np.where(saturated[..., None], 0.0, self.p.dt * err)
            self.eta = np.clip(self.eta + grow, -self.integral_limit, self.integral_limit)
        if z.ndim == 1:
            self.info = {"saturated": float(saturated)}
            for j, v in enumerate(self.eta):
                self.info[f"integral_{j}"] = float(v)
        return u


def hover_lqr(p: PlanarParams, Q, R, *, Qi=None, integral_idx=(2,), **kw) -> LQRController:
    """LQR(I) hover regulator of ``p`` at the origin, Euler-discretized like the seeds.

    ``Qi`` weights the integral states of ``z[integral_idx]`` (default: y);
    None designs a plain LQR.
    """
    z0, u0 = np.zeros(NX), hover_control(p)
    A, B = jacobians(z0, u0, p)
    Q = np.asarray(Q, float)
    R = np.asarray(R, float)
    if Qi is None:
        g = dlqr(A, B, Q, R)
        return LQRController(p, g.K, z0, u0, **kw)
    idx = tuple(integral_idx)
    Aa, Ba = integral_augmented(A, B, idx, p.dt)
    Qa = np.zeros((NX + len(idx),) * 2)
    Qa[:NX, :NX] = Q
    Qa[NX:, NX:] = np.diag(np.broadcast_to(np.asarray(Qi, float), (len(idx),)))
    g = dlqr(Aa, Ba, Qa, R)
    return LQRController(p, g.K[:, :NX], z0, u0, Ki=g.K[:, NX:], integral_idx=idx, **kw)
