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

__all__ = ["LQRGain", "dlqr", "kick_size", "wrench_matrix", "allocate_attitude_priority", "allocate_clip", "allocate_weighted",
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


def kick_size(z, z_pred) -> float:
    """The kick test of the hover and circle controllers: ``max(|dvx|, |dvy|, |domega|/2)`` of
    the measured state ``z`` against the model's one-step prediction ``z_pred`` ([6] each)."""
    e = np.asarray(z, float) - np.asarray(z_pred, float)
    return max(abs(e[1]), abs(e[3]), abs(e[5]) / 2.0)


def state_error(z, z_ref) -> np.ndarray:
    """``z - z_ref`` with the angle error wrapped to ``(-pi, pi]``; ``[..., 6]``."""
    e = np.asarray(z, float) - np.asarray(z_ref, float)
    e[..., TH] = -np.remainder(-e[..., TH] + np.pi, 2.0 * np.pi) + np.pi
    return e


def lqr_control(z, z_ref, u_ref, K, p: PlanarParams, *, error_limit=None,
                allocation: str = "attitude_priority", tilt_schedule: bool = True,
                max_tilt_gain: float = 2.0, tilt_limit: float | None = None,
                rate_limit: float | None = None, torque_weight: float = 10.0,
                extra=None, inner=None) -> np.ndarray:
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
        inner: ``[..., 2]`` additional ``du`` added after the nested saturations (feedback
            on actuator states, an inner loop: not an outer-loop demand).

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
    if inner is not None:
        w_in = np.asarray(inner, float) @ wrench_matrix(p).T
        T = T + w_in[..., 0]
        tau = tau + w_in[..., 1]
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
        # Optional feedback on actuator states (set by ActuatorPredictor): du = inner_gain @ inner_state.
        self.inner_gain = None
        self.inner_state = None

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
                        torque_weight=self.torque_weight,
                        inner=None if self.inner_gain is None or self.inner_state is None
                        else self.inner_state @ self.inner_gain.T)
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


class ActuatorPredictor:
    r"""Wrap a hover controller with a model of the actuator it cannot see.

    The plant may apply a command one step late (``delay``) and through a
    first-order motor lag of unknown time constant; the LQR design assumes
    neither.  This wrapper keeps the command in flight and the estimated
    rotor thrusts ``a`` (the nominal lag ``tau`` run on the commands sent),
    and gives the wrapped law the predicted state at the time its command
    starts acting (a one-step predictor, which for a pure input delay is the
    optimal LQR of the delay-augmented model: ``u = K z_{k+1|k}``)::

        f_k   = a_k + (u_in - a_k) (1 - tau/dt (1 - e^{-dt/tau}))     (mean thrust over the step)
        z_{k+1|k} = F_mhat(z_k, f_k),   a_{k+1} = u_in + (a_k - u_in) e^{-dt/tau},

    ``u_in`` being the command in flight (the previous one when ``delay``).

    Mass (thrust gain) estimate: ``dvy/dt + g = c(theta) T / m`` gives ``1/m``
    by exponentially forgetting least squares over steps with a small
    prediction error (kicks excluded); the hover thrust of the wrapped law is
    set to ``mhat g`` and its integral state is bled by the change.
    """

    def __init__(self, base: "LQRController", p: PlanarParams, *, delay: int = 1, tau: float = 0.015,
                 estimate_mass: bool = True, forget: float = 0.98, mass_bounds=(0.5, 1.6),
                 kick_threshold: float = 0.25):
        self.base = base
        self.p = p
        self.delay = int(delay)
        self.tau = float(tau)
        self.estimate_mass = estimate_mass
        self.forget = forget
        self.mass_bounds = mass_bounds
        self.kick_threshold = kick_threshold
        self.reset()

    def reset(self):
        self.base.reset() if hasattr(self.base, "reset") else None
        self.u_prev = None
        self.a = None
        self.z_prev = None
        self.f_prev = None
        self.z_pred_prev = None
        self.num = 0.0
        self.den = 0.0
        self.mhat = self.p.mass
        self.info = {}

    def _mean_and_next(self, a, u_in):
        if self.tau <= 0:
            return u_in, u_in.copy()
        r = self.p.dt / self.tau
        e = np.exp(-r)
        mean = u_in + (a - u_in) * (1.0 - e) / r
        return mean, u_in + (a - u_in) * e

    def __call__(self, z, i):
        from quadsim.planar import discrete_step
        z = np.asarray(z, float)
        p = self.p
        u_hover = hover_control(p)
        if self.a is None:
            self.a = u_hover.copy()
            self.u_prev = u_hover.copy()
        # Mass estimate from the last step (the thrust that acted: f_prev).
        kick = False
        if self.z_prev is not None and self.z_pred_prev is not None:
            kick = kick_size(z, self.z_pred_prev) > self.kick_threshold
            if self.estimate_mass and not kick:
                T = float(self.f_prev.sum())
                acc = (z[3] - self.z_prev[3]) / p.dt + p.gravity
                c = np.cos(self.z_prev[TH])
                self.num = self.forget * self.num + T * c * acc
                self.den = self.forget * self.den + (T * c) ** 2
                if self.den > 1e-9 and self.num > 1e-9:
                    m = self.den / self.num
                    lo, hi = self.mass_bounds
                    self.mhat = float(np.clip(m, lo * p.mass, hi * p.mass))
        pm = p.replace(mass=self.mhat)
        u_in = self.u_prev if self.delay else None
        if self.delay:
            f, a_next = self._mean_and_next(self.a, u_in)
            z_in = discrete_step(z, f, pm)
        else:
            f, a_next, z_in = None, self.a, z
        if self.estimate_mass:
            self.base.u_ref = hover_control(pm)
        if getattr(self.base, "inner_gain", None) is not None:
            self.base.inner_state = (a_next if self.delay else self.a) - self.base.u_ref
        u = np.asarray(self.base(z_in, i), float)
        if not self.delay:
            f, a_next = self._mean_and_next(self.a, u)
            z_pred = discrete_step(z, f, pm)
        else:
            z_pred = z_in
        self.z_prev, self.f_prev, self.z_pred_prev = z.copy(), f, z_pred
        self.a = a_next
        self.u_prev = u.copy()
        self.info = dict(getattr(self.base, "info", {}))
        self.info["mass_estimate"] = self.mhat
        self.info["kick_detected"] = float(kick)
        return u


def lag_augmented_gain(p: PlanarParams, Q, R, *, Qi=None, tau: float = 0.015, rotor_weight: float = 0.0):
    r"""Hover LQR(I) gain of the model with a first-order rotor lag ``tau`` [s].

    State ``[dz (6), eta (height integral), da (2 rotor thrusts)]``, Euler model
    with the mean thrust over the step::

        dz+  = A dz + B (c da + (1 - c) du),  c = (1 - e^{-dt/tau}) tau/dt,
        eta+ = eta + dt dy,                   da+ = e^{-dt/tau} da + (1 - e^{-dt/tau}) du.

    Returns ``(Kz [2, 6], Ki [2, 1], Ka [2, 2])``, ``du = Kz dz + Ki eta + Ka da``.
    """
    z0, u0 = np.zeros(NX), hover_control(p)
    A, B = jacobians(z0, u0, p)
    Aa, Ba = integral_augmented(A, B, (2,), p.dt) if Qi is not None else (A, B)
    n = Aa.shape[0]
    e = np.exp(-p.dt / tau)
    c = (1.0 - e) * tau / p.dt
    Ax = np.zeros((n + 2, n + 2))
    Ax[:n, :n] = Aa
    Ax[:NX, n:] = c * B
    Ax[n:, n:] = e * np.eye(2)
    Bx = np.zeros((n + 2, 2))
    Bx[:NX] = (1.0 - c) * B
    Bx[n:] = (1.0 - e) * np.eye(2)
    Qx = np.zeros((n + 2, n + 2))
    Qx[:NX, :NX] = np.asarray(Q, float)
    if Qi is not None:
        Qx[NX, NX] = float(Qi)
    Qx[n:, n:] = rotor_weight * np.eye(2)
    g = dlqr(Ax, Bx, Qx, np.asarray(R, float))
    return g.K[:, :NX], (g.K[:, NX:n] if Qi is not None else None), g.K[:, n:]


class ActuatorIdentifyingHover:
    r"""Hover regulator that identifies the actuator (delay, lag) online and switches design.

    Hypotheses ``h = (delay_h, tau_h)`` each carry a controller (an
    :class:`LQRController` designed for that actuator) and a model of the
    rotor thrusts that act, ``f_h`` (the commands sent, delayed by
    ``delay_h`` steps and run through a first-order lag ``tau_h``; exact mean
    over the step).  The rate row of the model is mass-free,
    ``omega_{k+1} = omega_k + dt r (f_1 - f_2) / I``, so its one-step
    prediction error scores each hypothesis::

        S_h <- lambda S_h + (omega_{k+1} - omega_k - dt r (f_h1 - f_h2)/I)^2

    (steps where every hypothesis misses by more than ``kick_threshold`` are
    kicks and skipped).  The active hypothesis starts at the first one and
    switches to ``argmin S_h`` when that is below ``switch_ratio`` times the
    active one's score.  With a delay the active law gets the predicted state
    ``F_mhat(z_k, f_h(k))`` (one-step predictor); with a lag design it also
    gets the predicted rotor thrusts as its lag states.  ``mhat`` from the
    vertical acceleration as in :class:`ActuatorPredictor` sets the hover
    thrust.
    """

    def __init__(self, p: PlanarParams, hypotheses, *, forget: float = 0.97, switch_ratio: float = 0.5,
                 kick_threshold: float = 0.2, estimate_mass: bool = True, mass_forget: float = 0.98,
                 mass_bounds=(0.5, 1.6), vertical_kick_threshold: float | None = None):
        self.p = p
        self.vertical_kick_threshold = vertical_kick_threshold
        self.hyp = [(int(d), float(t), c) for d, t, c in hypotheses]
        self.forget, self.switch_ratio, self.kick_threshold = forget, switch_ratio, kick_threshold
        self.estimate_mass, self.mass_forget, self.mass_bounds = estimate_mass, mass_forget, mass_bounds
        self.reset()

    def reset(self):
        for _, _, c in self.hyp:
            c.reset()
        uh = hover_control(self.p)
        n = len(self.hyp)
        self.a = [uh.copy() for _ in range(n)]          # filter state (thrust acting) at step start
        self.f = [uh.copy() for _ in range(n)]          # mean thrust of the last step
        self.sent = [uh.copy(), uh.copy()]              # u_{k-1}, u_{k-2}
        self.S = np.zeros(n)
        self.active = 0
        self.z_prev = None
        self.num = self.den = 0.0
        self.mhat = self.p.mass
        self.info = {}

    @staticmethod
    def _mean_next(a, u_in, tau, dt):
        if tau <= 0:
            return u_in.copy(), u_in.copy()
        r = dt / tau
        e = np.exp(-r)
        return u_in + (a - u_in) * (1.0 - e) / r, u_in + (a - u_in) * e

    def __call__(self, z, i):
        return self.commit(self.propose(z, i))

    def propose(self, z, i):
        """Score the hypotheses and update the mass estimate with the new state ``z``; return the
        active law's command.  :meth:`commit` must follow with the command actually sent."""
        from quadsim.planar import discrete_step
        z = np.asarray(z, float)
        p = self.p
        kick = False
        if self.z_prev is not None:
            k_rate = p.dt * p.arm / p.inertia
            err = np.array([z[5] - self.z_prev[5] - k_rate * (f[0] - f[1]) for f in self.f])
            kick = bool(np.min(np.abs(err)) > self.kick_threshold)
            if not kick:
                self.S = self.forget * self.S + err ** 2
                best = int(np.argmin(self.S))
                if self.S[best] < self.switch_ratio * self.S[self.active]:
                    old = self.hyp[self.active][2]
                    new = self.hyp[best][2]
                    new.eta = np.array(old.eta, float, copy=True)
                    self.active = best
                T = float(self.f[self.active].sum())
                c = np.cos(self.z_prev[TH])
                acc = (z[3] - self.z_prev[3]) / p.dt + p.gravity
                if (self.vertical_kick_threshold is not None
                        and abs(acc - c * T / self.mhat) * p.dt > self.vertical_kick_threshold):
                    kick = True     # a vertical kick the rate test missed: keep it out of the mass fit
                if self.estimate_mass and not kick:
                    self.num = self.mass_forget * self.num + T * c * acc
                    self.den = self.mass_forget * self.den + (T * c) ** 2
                    if self.den > 1e-9 and self.num > 1e-9:
                        lo, hi = self.mass_bounds
                        self.mhat = float(np.clip(self.den / self.num, lo * p.mass, hi * p.mass))
        pm = p.replace(mass=self.mhat)
        d, tau, ctrl = self.hyp[self.active]
        ctrl.u_ref = hover_control(pm)
        if d:
            f_now, a_next = self._mean_next(self.a[self.active], self.sent[d - 1], tau, p.dt)
            z_in = discrete_step(z, f_now, pm)
            a_in = a_next
        else:
            z_in, a_in = z, self.a[self.active]
        if getattr(ctrl, "inner_gain", None) is not None:
            ctrl.inner_state = a_in - ctrl.u_ref
        u = np.asarray(ctrl(z_in, i), float)
        self._pending = (z.copy(), kick, ctrl)
        return u

    def commit(self, u):
        """Propagate every hypothesis' actuator model with the command ``u`` actually sent."""
        z, kick, ctrl = self._pending
        u = np.asarray(u, float)
        hist = [u, self.sent[0], self.sent[1]]
        for h, (dh, th, _) in enumerate(self.hyp):
            self.f[h], self.a[h] = self._mean_next(self.a[h], hist[dh], th, self.p.dt)
        self.sent = [u.copy(), self.sent[0]]
        self.z_prev = z
        self.info = dict(getattr(ctrl, "info", {}))
        self.info.update(mass_estimate=self.mhat, actuator_hypothesis=float(self.active),
                         kick_detected=float(kick))
        return u

    @property
    def thrust_acting(self) -> np.ndarray:
        """The active hypothesis' mean rotor thrusts over the last step [N]."""
        return self.f[self.active]

    def confident(self, h: int, ratio: float) -> bool:
        """Whether hypothesis ``h`` scores below ``ratio`` times every other one (identified)."""
        others = np.delete(self.S, h)
        return bool(len(others) == 0 or (self.S[h] > 0 and np.all(self.S[h] < ratio * others)))


class KickRecoveryHover:
    r"""Supervisor: the actuator-identifying hover, plus a constrained re-plan for the kicks it
    cannot absorb on an identified, instant actuator.

    ``base`` (an :class:`ActuatorIdentifyingHover`) runs at every step: it keeps identifying the
    actuator and the mass, and its LQR(I) command is sent unless the supervisor is *engaged*.
    A kick (one-step prediction error of the model with the acting thrust and ``mhat``,
    ``max(|dvx|, |dvy|, |domega|/2) > kick_threshold``) makes the supervisor consider a re-plan
    during the next ``engage_window`` steps, as soon as these gates hold:

    * the active hypothesis is ``instant`` (no delay, no lag) and identified
      (:meth:`ActuatorIdentifyingHover.confident`, score below ``confidence`` x every other one);
    * the plant is light: ``mhat < light_ratio m`` (the torque available near hover,
      ``2 r mhat g / 2``, is what limits; heavy and nominal plants keep the LQR);
    * the re-plan pays: the plan's cost is below ``gain`` x the cost of the LQR law's own
      closed-loop rollout on the same model and cost (the LQR predicted to saturate / lose).

    Re-plan: from the measured state, box-constrained iLQR (:func:`controllers.ilqr.ilqr`, the
    shared backward pass with ``box_qp``) on the model with ``mhat`` (``method``, RK4 by default:
    the plant is continuous), a generic regulation cost constant in time::

        min sum_{n<H} 1/2 |z_n|^2_Q + 1/2 |u_n - u*_mhat|^2_R + 1/2 |z_H|^2_{P_inf},  0 <= u_n <= 10,

    warm-started with the LQR rollout's controls (``max_iter``), then re-solved every
    ``every`` steps from the measured state with ``warm_iter`` iterations (real-time iteration),
    tracked in between by TVLQR gains along the plan and the weighted allocation.  Released to the
    LQR when the state is back inside ``release`` (|position|, |velocity|, |theta|, |omega|), on a
    kick whose gates fail, or when the plan runs out.
    """

    def __init__(self, base: "ActuatorIdentifyingHover", p: PlanarParams, Q, R, *, instant: int = 0,
                 horizon: int = 100, every: int = 2, max_iter: int = 30, warm_iter: int = 3,
                 method: str = "rk4", light_ratio: float = 0.9, confidence: float = 0.5,
                 gain: float = 1.0, engage_window: int = 30, kick_threshold: float = 0.25,
                 release=(0.05, 0.1, 0.05, 0.3), torque_weight: float = 3.95, track_Q=None, track_R=None,
                 time_weight=None, release_ratio=None, release_every: int = 10,
                 engage_distance: float = 0.0, peak_margin: float = -np.inf, engage_delay: int = 0):
        self.base, self.p = base, p
        self.Q, self.R = np.asarray(Q, float), np.asarray(R, float)
        self.track_Q = self.Q if track_Q is None else np.asarray(track_Q, float)
        self.track_R = self.R if track_R is None else np.asarray(track_R, float)
        self.instant, self.H, self.every = int(instant), int(horizon), int(every)
        self.max_iter, self.warm_iter, self.method = int(max_iter), int(warm_iter), method
        self.light_ratio, self.confidence, self.gain = float(light_ratio), float(confidence), float(gain)
        self.engage_window, self.kick_threshold = int(engage_window), float(kick_threshold)
        self.release = tuple(release)
        self.torque_weight = torque_weight
        self.time_weight = None if time_weight is None else tuple(float(v) for v in time_weight)
        self.release_ratio = None if release_ratio is None else float(release_ratio)
        self.release_every = int(release_every)
        self.engage_distance, self.peak_margin = float(engage_distance), float(peak_margin)
        self.engage_delay = int(engage_delay)
        self.reset()

    def reset(self):
        self.base.reset()
        self.i_kick = 0
        self.decisions = []          # one dict per engagement decision (costs, predicted peak distances)
        self.plan = None            # (start step, zs [H+1, 6], us [H, 2], K [H, 2, 6])
        self.prev = None            # (z, thrust acting over the step) of the last call
        self.candidate = None       # step of the last kick still waiting for a decision
        self.info = {}

    def _model(self, mhat):
        from .ilqr import PlanarModel
        return PlanarModel(self.p.replace(mass=mhat), self.method)

    def _cost(self, pm, i):
        from quadsim.costs import QuadraticCost
        H = self.H
        A, B = jacobians(np.zeros(NX), hover_control(pm), pm, self.method)
        Q = np.broadcast_to(self.Q, (H + 1, NX, NX)).copy()
        Q[-1] = dlqr(A, B, self.Q, self.R).P
        if self.time_weight is not None:
            # Time-weighted error (ITSE-like): W(t) = 1 + (t / t_w)^k, t the time since the kick.
            k, t_w = self.time_weight
            t = (i - self.i_kick + np.arange(H + 1)) * self.p.dt
            Q *= (1.0 + (t / t_w) ** k)[:, None, None]
        return QuadraticCost(Q=Q, z_ref=np.zeros((H + 1, NX)), R=np.broadcast_to(self.R, (H, 2, 2)).copy(),
                             u_ref=np.tile(hover_control(pm), (H, 1)))

    def _lqr_rollout(self, z, i, pm):
        """The active LQR law's closed loop on the planning model (a copy: no side effects)."""
        import copy
        from quadsim.planar import discrete_step
        ctrl = copy.deepcopy(self.base.hyp[self.base.active][2])
        zs, us = [np.asarray(z, float)], []
        for n in range(self.H):
            u = np.asarray(ctrl(zs[-1], i + n), float)
            us.append(u)
            zs.append(discrete_step(zs[-1], u, pm, self.method))
        return np.array(zs), np.array(us)

    def _solve(self, z, guess, iters, model, cost):
        from .ilqr import ilqr, tracking_gains
        res = ilqr(model, cost, z, guess, max_iter=iters, rtol=1e-3)
        return res, tracking_gains(model, res.zs, res.us, self.track_Q, self.track_R, QN=cost.Q[-1])

    def _released(self, z):
        rp, rv, rth, rw = self.release
        return (np.hypot(z[0], z[2]) < rp and np.hypot(z[1], z[3]) < rv and abs(z[TH]) < rth
                and abs(z[TH + 1]) < rw)

    def __call__(self, z, i):
        import time

        from quadsim.planar import discrete_step
        t0 = time.perf_counter()
        z = np.asarray(z, float)
        if not np.all(np.isfinite(z)):
            z = np.zeros(NX)
        b = self.base
        u_lqr = b.propose(z, i)
        mhat = b.mhat
        pm = self.p.replace(mass=mhat)
        kick = i == 0
        if self.prev is not None:
            zp = discrete_step(self.prev[0], self.prev[1], pm, self.method)
            kick = kick or kick_size(z, zp) > self.kick_threshold
        if kick:
            self.candidate = self.i_kick = i
            if self.plan is not None and not self._gates():
                self.plan = None
        solved, iters, engaged_now = False, 0, False
        if (self.candidate is not None and self.engage_delay <= i - self.candidate <= self.engage_window
                and self._gates()):
            model, cost = self._model(mhat), self._cost(pm, i)
            zl, ul = self._lqr_rollout(z, i, pm)
            res, K = self._solve(z, ul, self.max_iter, model, cost)
            iters, solved = res.iterations, True
            peak_l = float(np.max(np.hypot(zl[:, 0], zl[:, 2])))
            peak_p = float(np.max(np.hypot(res.zs[:, 0], res.zs[:, 2])))
            self.last_decision = dict(step=i, lqr_cost=float(cost.value(zl, ul)), plan_cost=float(res.cost),
                                      lqr_peak=peak_l, plan_peak=peak_p)
            self.decisions.append(self.last_decision)
            if (res.cost < self.gain * cost.value(zl, ul) and peak_l > self.engage_distance
                    and peak_p < peak_l - self.peak_margin):
                self.plan = (i, res.zs, res.us, K)
                engaged_now = True
            self.candidate = None
        elif self.candidate is not None and i - self.candidate > self.engage_window:
            self.candidate = None
        if self.plan is not None and not engaged_now:
            j = i - self.plan[0]
            if j >= len(self.plan[2]) or self._released(z) or self.base.active != self.instant:
                self.plan = None
            elif self.every and j % self.every == 0:
                warm = np.vstack([self.plan[2][j:], np.repeat(self.plan[2][-1:], j, axis=0)])
                model, cost = self._model(mhat), self._cost(pm, i)
                res, K = self._solve(z, warm, self.warm_iter, model, cost)
                iters, solved = res.iterations, True
                self.plan = (i, res.zs, res.us, K)
                if (self.release_ratio is not None and (i - self.i_kick) % self.release_every == 0
                        and cost.value(*self._lqr_rollout(z, i, pm)) <= self.release_ratio * res.cost):
                    self.plan = None          # the LQR law is as good from here: hand back
        if self.plan is not None:
            j = i - self.plan[0]
            _, zs, us, K = self.plan
            u = us[j] + K[j] @ state_error(z, zs[j])
            u = np.clip(allocate_weighted(u[0] + u[1], self.p.arm * (u[0] - u[1]), self.p, self.torque_weight),
                        self.p.u_min, self.p.u_max)
        else:
            u = u_lqr
        b.commit(u)
        self.prev = (z.copy(), b.thrust_acting.copy())
        self.info = dict(b.info)
        self.info.update(replan=float(solved), iterations=float(iters), engaged=float(self.plan is not None),
                         solve_time=time.perf_counter() - t0)
        return u

    def _gates(self) -> bool:
        b = self.base
        return (b.active == self.instant and b.confident(self.instant, self.confidence)
                and b.mhat < self.light_ratio * self.p.mass)
