r"""Receding-horizon MPC of the planar quadrotor on the SQP of ``controllers/sqp.py``.

At control step ``i`` with measured state ``x`` the controller solves::

    min  sum_{k=0}^{N} 1/2 |z_k - zr_{i+k}|_Q^2 + sum_{k<N} 1/2 |u_k - ur_{i+k}|_R^2
         + rho sum_{k=1}^{N} max(0, y_min - y_k)
    s.t. z_0 = x,  z_{k+1} = F(z_k, u_k)   (the analytic model, Euler or RK4),
         u_min <= u_k <= u_max,

(terminal weight ``QN = QN_factor Q``) and applies ``u_0``.  The altitude bound
``y >= y_min`` is an exact L1 penalty with a slack per stage, so the QP stays
feasible after any push; ``rho`` is far above its multiplier.  Two modes:

* ``"rti"``: real-time iteration, one SQP step (one QP, full step, no line
  search) per control step from the shifted previous solution;
* ``"converged"``: SQP iterations with the filter line search until the KKT
  tolerances hold (or ``max_iter``).

Offset-free: the model's thrust gain ``kappa`` (thrust acceleration
``kappa (u1 + u2) / m``; a mass error is ``kappa != 1``) is estimated from the
one-step velocity residual ``r = v_i - F_kappa(z_{i-1}, u_{i-1})_v`` by a damped
Gauss-Newton step ``kappa += beta (s'r) / (s's + eps)``, ``s = dF_v/dkappa``;
residuals above a gate (kicks) are skipped.  A constant additive disturbance
would be wrong here: the thrust direction turns with the loop.

Warm start: the previous solution shifted by one stage, its last control
repeated and its last state propagated by the model; the first call starts
from the reference window with ``z_0 = x``.  A QP that fails is reported in
``info["status"]`` and the controller falls back on the shifted previous plan
(its first control), never on the failed QP's answer.

``ctrl.plan`` is the ``[N + 1, 6]`` predicted state trajectory of the last
solve; ``ctrl.info`` holds ``solve_time`` [s], ``iterations``, ``status``
(the :class:`controllers.sqp.SQPStatus` index: 0 converged, 1 max_iter, ...),
``qp_iterations``, ``cost``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from quadsim import planar
from quadsim.params import PlanarParams

from .sqp import OCP, SQP, STATUS_CODE, QuadraticCost, SQPOptions, SQPStatus, StageConstraint

__all__ = ["MPCConfig", "MPC", "planar_model"]


def planar_model(p: PlanarParams, method: str = "rk4"):
    """Batched ``(dynamics, jacobians)`` of the analytic model for :class:`controllers.sqp.OCP`."""

    def dynamics(z, u, k):
        return planar.discrete_step(z, u, p, method)

    def jacobians(z, u, k):
        return planar.jacobians(z, u, p, method)

    return dynamics, jacobians


@dataclass(frozen=True)
class MPCConfig:
    """MPC options.

    Attributes:
        N: horizon [steps].
        Q: ``[6]`` diagonal state weights; R: per-rotor control weight (or ``[2]``).
        QN_factor: terminal weight ``QN = QN_factor * Q``.
        y_penalty: L1 penalty weight ``rho`` of ``y < y_min`` (None: no altitude constraint).
        y_min: altitude bound [m].
        mode: ``"rti"`` or ``"converged"``.
        max_iter: SQP iteration cap in converged mode.
        method: model integrator, ``"euler"`` or ``"rk4"``.
        track_controls: weight ``u - u_ref`` (else ``u - u_hover``).
        qp_eps_abs: ProxSuite tolerance.
        tol_stationarity: KKT tolerance of the converged mode (stationarity).
        tol_feasibility: its feasibility tolerance (defects in the state's units: 1e-5 m,
            m/s, rad; a full step from the shifted plan leaves ~2e-6, which a tighter
            value would spend a second SQP iteration on).
        soft_quadratic: ``eps`` of the slacks' ``eps/2 s^2``.
        observer_gain: gain ``beta`` of the thrust-gain estimate (None: off).
        observer_gate: residuals [m/s] larger than this (a kick) are not used.
    """

    N: int = 50
    Q: tuple = (20.0, 1.0, 20.0, 1.0, 5.0, 0.2)
    R: float | tuple = 0.05
    QN_factor: float = 5.0
    y_penalty: float | None = 200.0
    y_min: float = 0.0
    mode: str = "rti"
    max_iter: int = 20
    method: str = "rk4"
    track_controls: bool = True
    qp_eps_abs: float = 1e-7
    tol_stationarity: float = 1e-5
    tol_feasibility: float = 1e-5
    soft_quadratic: float = 1.0
    observer_gain: float | None = 0.3
    observer_gate: float = 0.2

    def __post_init__(self):
        if self.mode not in ("rti", "converged"):
            raise ValueError(f"mode must be 'rti' or 'converged', got {self.mode!r}")
        if self.N < 1:
            raise ValueError(f"N must be >= 1, got {self.N}")


class MPC:
    """``ctrl(z, i) -> u``: the MPC above, tracking ``z_ref`` / ``u_ref``.

    Args:
        params: model parameters.
        z_ref: ``[T + 1, 6]`` reference states (the last row is held beyond ``T``).
        u_ref: ``[T, 2]`` reference controls (the last row held beyond).
        config: :class:`MPCConfig`.
    """

    def __init__(self, params: PlanarParams, z_ref, u_ref=None, config: MPCConfig | None = None):
        self.p = params
        self.cfg = cfg = config or MPCConfig()
        self.z_ref = np.asarray(z_ref, float)
        T = len(self.z_ref) - 1
        self.u_ref = (np.full((T, 2), params.hover_thrust) if u_ref is None else np.asarray(u_ref, float))
        N = cfg.N
        self.kappa = 1.0
        self._pm = params
        self._last = None           # (z, u) of the previous call, for the residual

        def dynamics(z, u, k):
            return planar.discrete_step(z, u, self._pm, cfg.method)

        def jacobians(z, u, k):
            return planar.jacobians(z, u, self._pm, cfg.method)

        self.dynamics, self.jacobians = dynamics, jacobians
        Qd = np.asarray(cfg.Q, float)
        self._Q = np.tile(Qd, (N + 1, 1))
        self._Q[N] *= cfg.QN_factor
        self._R = np.tile(np.broadcast_to(np.asarray(cfg.R, float), (2,)), (N, 1))
        cons = ()
        if cfg.y_penalty is not None:
            cz = np.zeros((1, 6))
            cz[0, 2] = 1.0
            cons = (StageConstraint.linear(cz, np.zeros((1, 2)), cfg.y_min, np.inf, np.arange(1, N + 1),
                                           soft=cfg.y_penalty, name="altitude"),)
        self._constraints = cons
        if cfg.mode == "rti":
            opts = SQPOptions(max_iter=1, line_search=False, final_kkt=False, qp_eps_abs=cfg.qp_eps_abs,
                              check_kkt=False, soft_quadratic=cfg.soft_quadratic)
        else:
            opts = SQPOptions(max_iter=cfg.max_iter, qp_eps_abs=cfg.qp_eps_abs,
                              tol_stationarity=cfg.tol_stationarity, tol_feasibility=cfg.tol_feasibility,
                              tol_complementarity=1e-6, soft_quadratic=cfg.soft_quadratic)
        self.solver = SQP(opts)
        self._prev = None
        self.plan = None
        self.info: dict = {}
        self.last_result = None

    def reset(self):
        self._prev = None
        self.plan = None
        self.kappa = 1.0
        self._pm = self.p
        self._last = None

    def _update_kappa(self, z):
        zl, ul = self._last
        eps = 1e-3
        f0 = planar.discrete_step(zl, ul, self._pm, self.cfg.method)
        f1 = planar.discrete_step(zl, ul, self.p.replace(mass=self.p.mass / (self.kappa + eps)), self.cfg.method)
        iv = [1, 3]
        r = (z - f0)[iv]
        if np.max(np.abs(r)) > self.cfg.observer_gate:
            return
        sens = (f1 - f0)[iv] / eps
        self.kappa += self.cfg.observer_gain * float(sens @ r) / float(sens @ sens + 1e-4)
        self.kappa = float(np.clip(self.kappa, 0.5, 1.5))
        self._pm = self.p.replace(mass=self.p.mass / self.kappa)

    def _window(self, i: int):
        N = self.cfg.N
        T = len(self.z_ref) - 1
        kz = np.minimum(np.arange(i, i + N + 1), T)
        ku = np.minimum(np.arange(i, i + N), len(self.u_ref) - 1)
        return self.z_ref[kz], self.u_ref[ku]

    def __call__(self, z, i):
        t0 = time.perf_counter()
        p, cfg = self.p, self.cfg
        z = np.asarray(z, float)
        zr, ur = self._window(int(i))
        if not np.all(np.isfinite(z)):
            z = zr[0].copy()
        if cfg.observer_gain is not None and self._last is not None:
            self._update_kappa(z)
        uref = ur if cfg.track_controls else np.full_like(ur, p.hover_thrust)
        cost = QuadraticCost(Q=self._Q, zref=zr, R=self._R, uref=uref)
        ocp = OCP(self.dynamics, self.jacobians, cost, x0=z, u_lo=p.u_min, u_hi=p.u_max,
                  constraints=self._constraints)
        if self._prev is None:
            zg, ug, duals = zr.copy(), ur.copy(), None
            zg[0] = z
        else:
            zg, ug, duals = self._prev
        res = self.solver.solve(ocp, zg, ug, duals=duals)
        self.last_result = res
        if res.ok:
            u = res.u[0]
            self.plan = res.z
            self._prev = res.shifted(self.dynamics, duals=cfg.mode == "converged")
        else:
            # never apply a failed QP: fall back on the shifted previous plan
            u = ug[0]
            self.plan = zg
            self._prev = (np.vstack([zg[1:], zg[-1:]]), np.vstack([ug[1:], ug[-1:]]), None)
        u = np.clip(u, p.u_min, p.u_max)
        self._last = (z.copy(), u.copy())
        self.info = {
            "solve_time": time.perf_counter() - t0,
            "iterations": float(res.iterations),
            "status": float(STATUS_CODE[res.status]),
            "qp_iterations": float(sum(e.qp_iterations for e in res.log)),
            "qp_time": res.qp_time,
            "converged": float(res.status is SQPStatus.CONVERGED),
            "elastic_fallbacks": float(self.solver.elastic_fallbacks),
            "kappa": self.kappa,
        }
        return u
