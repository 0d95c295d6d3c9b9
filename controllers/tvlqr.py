r"""Finite-horizon time-varying LQ tracking (seed 001, Part 3) along a reference.

Linearize the discrete model (Euler, as in the seeds, or RK4) along the
linearization trajectory ``(zbar_n, ubar_n)``::

    dz_{n+1} = A_n dz_n + B_n du_n + c_n,    c_n = F(zbar_n, ubar_n) - zbar_{n+1},
    dz = z - zbar,  du = u - ubar,

(``c_n`` is zero for a reference consistent with the discrete model and
carries the discretization residual of a continuous flat reference, or the
whole inconsistency of the seeds' naive one), and minimize the tracking cost
against the *desired* states ``zdes_n`` (which may differ from ``zbar_n``)::

    sum_n 1/2 (z_n - zdes_n)'Q(z_n - zdes_n) + 1/2 du_n'R du_n + 1/2 (z_N - zdes_N)'Q_N(...),

i.e. ``q_n = -Q (zdes_n - zbar_n)``.  The shared backward pass
(:func:`controllers.riccati.backward_pass`) returns ``K_n, k_n, P_n, p_n`` and
the policy is ``u_n = ubar_n + K_n (z_n - zbar_n) + k_n``.

Optional integral action: the position errors' running sums
``eta_{n+1} = eta_n + dt (z_n - zdes_n)[idx]`` are appended to the state and
weighted by ``Qi`` in the same pass (a time-varying LQI); the controller keeps
``eta`` and integrates only while no rotor is at its bound (anti-windup).  It
removes the offset a mass mismatch causes: the feedforward thrust is the
model's, wrong by the mass error.

The controller accepts any state (angle errors are wrapped; beyond the horizon
it holds the last stage) and returns thrusts inside ``[u_min, u_max]``
through the allocation of :mod:`controllers.lqr`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from quadsim.params import PlanarParams
from quadsim.planar import NX, discrete_step, jacobians

from .lqr import dlqr, integral_augmented, lqr_control, state_error
from .riccati import backward_pass

__all__ = ["TVLQRPlan", "plan_tvlqr", "TVLQRController"]


@dataclass(frozen=True)
class TVLQRPlan:
    """Gains of the time-varying tracker.

    Attributes:
        z_bar: ``[N + 1, 6]`` linearization states; u_bar: ``[N + 1, 2]`` feedforward thrusts.
        z_des: ``[N + 1, 6]`` desired states of the cost.
        K: ``[N, 2, 6]`` state gains; Ki: ``[N, 2, m]`` integral gains (m = 0 without).
        k: ``[N, 2]`` feedforward corrections.
        P: ``[N + 1, nx, nx]``, p: ``[N + 1, nx]`` value function (nx = 6 + m).
        c: ``[N, 6]`` dynamics residuals along the linearization.
        integral_idx: state indices integrated.
        method: the model's integrator.
    """

    z_bar: np.ndarray
    u_bar: np.ndarray
    z_des: np.ndarray
    K: np.ndarray
    Ki: np.ndarray
    k: np.ndarray
    P: np.ndarray
    p: np.ndarray
    c: np.ndarray
    integral_idx: tuple
    method: str

    @property
    def horizon(self) -> int:
        return len(self.K)


def plan_tvlqr(params: PlanarParams, z_bar, u_bar, Q, R, *, QN=None, z_des=None,
               Qi=None, integral_idx=(0, 2), method: str = "euler") -> TVLQRPlan:
    """Backward pass of the tracker.

    Args:
        params: model parameters.
        z_bar: ``[N + 1, 6]``; u_bar: ``[N + 1, 2]`` (or ``[N, 2]``) linearization trajectory.
        Q: ``[6, 6]`` or ``[N, 6, 6]``; R: ``[2, 2]`` or ``[N, 2, 2]``.
        QN: ``[6, 6]`` terminal weight (default: the stationary LQR cost-to-go at ``zbar_N``).
        z_des: ``[N + 1, 6]`` desired states (default ``z_bar``).
        Qi: weights of the integral states (None: no integral action).
        integral_idx: state indices integrated when ``Qi`` is given (default x and y).
        method: ``"euler"`` (the seeds) or ``"rk4"``.
    """
    z_bar = np.asarray(z_bar, float)
    u_bar = np.asarray(u_bar, float)
    N = len(z_bar) - 1
    if len(u_bar) == N:
        u_bar = np.vstack([u_bar, u_bar[-1:]])
    if u_bar.shape != (N + 1, 2):
        raise ValueError(f"plan_tvlqr: u_bar must be [{N + 1}, 2] or [{N}, 2], got {u_bar.shape}")
    z_des = z_bar if z_des is None else np.asarray(z_des, float)
    A, B = jacobians(z_bar[:-1], u_bar[:-1], params, method)
    c = discrete_step(z_bar[:-1], u_bar[:-1], params, method) - z_bar[1:]
    Qn = np.broadcast_to(np.asarray(Q, float), (N, NX, NX))
    Rn = np.broadcast_to(np.asarray(R, float), (N, 2, 2))
    if QN is None:
        # Terminal cost: the stationary LQR cost-to-go at the last linearization
        # point, so the gains do not fade out towards the end of the horizon.
        AN, BN = jacobians(z_bar[-1], u_bar[-1], params, method)
        QN = dlqr(AN, BN, Qn[-1], Rn[-1]).P
    offset = state_error(z_des, z_bar)          # zdes - zbar, angle wrapped
    q = -np.einsum("nij,nj->ni", Qn, offset[:-1])
    qN = -QN @ offset[-1]
    idx = tuple(integral_idx) if Qi is not None else ()
    m = len(idx)
    if m:
        Aa = np.empty((N, NX + m, NX + m))
        Ba = np.empty((N, NX + m, 2))
        for n in range(N):
            Aa[n], Ba[n] = integral_augmented(A[n], B[n], idx, params.dt)
        # eta integrates z - zdes = dz - offset: the offset enters the affine term.
        ca = np.zeros((N, NX + m))
        ca[:, :NX] = c
        ca[:, NX:] = -params.dt * offset[:-1][:, list(idx)]
        Qa = np.zeros((N, NX + m, NX + m))
        Qa[:, :NX, :NX] = Qn
        Qa[:, NX:, NX:] = np.diag(np.broadcast_to(np.asarray(Qi, float), (m,)))
        qa = np.zeros((N, NX + m))
        qa[:, :NX] = q
        QNa = np.zeros((NX + m, NX + m))
        QNa[:NX, :NX] = QN
        QNa[NX:, NX:] = Qa[-1, NX:, NX:]
        qNa = np.zeros(NX + m)
        qNa[:NX] = qN
        res = backward_pass(Aa, Ba, Qa, qa, Rn, np.zeros((N, 2)), QNa, qNa, c=ca)
    else:
        res = backward_pass(A, B, Qn, q, Rn, np.zeros((N, 2)), QN, qN, c=c)
    return TVLQRPlan(z_bar=z_bar, u_bar=u_bar, z_des=z_des, K=res.K[:, :, :NX],
                     Ki=res.K[:, :, NX:], k=res.k, P=res.P, p=res.p, c=c, integral_idx=idx,
                     method=method)


class TVLQRController:
    """``ctrl(z, i) -> u = ubar_i + K_i (z - zbar_i) + Ki_i eta + k_i`` inside the thrust range.

    Args:
        params: model parameters; plan: a :class:`TVLQRPlan`.
        allocation, torque_weight, tilt_schedule, error_limit, tilt_limit, rate_limit:
            the saturation handling of :func:`controllers.lqr.lqr_control`.
        integral_limit: bound on each integral state [m s].

    Beyond the horizon the last stage's gains are held about ``zbar_N``.
    """

    def __init__(self, params: PlanarParams, plan: TVLQRPlan, *, allocation: str = "weighted",
                 torque_weight: float = 1.0, tilt_schedule: bool = False,
                 integral_limit: float = 0.1, error_limit=None, tilt_limit: float | None = None,
                 rate_limit: float | None = None):
        self.p = params
        self.gains = plan
        self.allocation = allocation
        self.torque_weight = torque_weight
        self.tilt_schedule = tilt_schedule
        self.integral_limit = float(integral_limit)
        self.error_limit = error_limit
        self.tilt_limit = tilt_limit
        self.rate_limit = rate_limit
        self.eta = np.zeros(len(plan.integral_idx))
        self.info: dict = {}

    def reset(self):
        self.eta = np.zeros(len(self.gains.integral_idx))

    def __call__(self, z, i):
        plan = self.gains
        z = np.asarray(z, float)
        n = int(np.clip(i, 0, plan.horizon - 1))
        nr = int(np.clip(i, 0, plan.horizon))
        if not np.all(np.isfinite(z)):
            z = plan.z_bar[nr].copy()
        extra = plan.k[n] + (plan.Ki[n] @ self.eta if len(self.eta) else 0.0)
        u = lqr_control(z, plan.z_bar[nr], plan.u_bar[nr], plan.K[n], self.p,
                        allocation=self.allocation, torque_weight=self.torque_weight,
                        tilt_schedule=self.tilt_schedule, extra=extra, error_limit=self.error_limit,
                        tilt_limit=self.tilt_limit, rate_limit=self.rate_limit)
        saturated = bool(np.any((u <= self.p.u_min + 1e-9) | (u >= self.p.u_max - 1e-9)))
        if len(self.eta) and not saturated:
            idx = list(plan.integral_idx)
            err = state_error(z, plan.z_des[nr])[idx]
            self.eta = np.clip(self.eta + self.p.dt * err, -self.integral_limit, self.integral_limit)
        self.info = {"saturated": float(saturated)}
        return u
