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
from quadsim.planar import NX, TH, discrete_step, jacobians

from .lqr import allocate_weighted, dlqr, integral_augmented, kick_size, lqr_control, state_error
from .riccati import backward_pass

__all__ = ["TVLQRPlan", "plan_tvlqr", "TVLQRController", "RecoveryReplanner"]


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


class RecoveryReplanner:
    r"""Receding-horizon, control-limited LQ tracking that re-plans from the measured state.

    The linear trackers above recover from the course's kicks (up to 1 m/s on
    vx, vy and 1 rad/s at once) exponentially; getting back near the reference
    by a deadline needs the thrust limits *in* the problem.  This controller
    solves, from the measured state ``z_i``, the finite-horizon problem::

        min  sum_{n=0}^{H-1} 1/2 |z_n - zdes_{i+n}|^2_{Q_n} + 1/2 |u_n - ubar_{i+n}|^2_R
             + 1/2 |z_H - zdes_{i+H}|^2_{P_H}
        s.t. z_{n+1} = F_mhat(z_n, u_n),  u_min <= u_n <= u_max,

    by box-constrained iLQR (:func:`controllers.ilqr.ilqr`, whose backward pass
    is the shared :func:`controllers.riccati.backward_pass`), with:

    * *recovery-deadline weights*: ``Q_n = Q`` on the stages less than
      ``deadline_steps`` after the last detected kick, ``Q_late`` from then on
      (default ``deadline_factor * Q``); ``P_H`` is the stationary cost-to-go of
      the weight of the last stage.  A small ``Q`` lets the plan give up tracking
      just after a kick in exchange for being back by the deadline; the velocity
      and attitude terms of ``Q_late`` make it arrive *calm*, so that the next
      kick does not add to a swing that is still going on;
    * the planning model ``F`` (``method``: Euler as in the seeds, or RK4, which
      predicts the continuous plant's bang-bang manoeuvres much better);
    * *kick detection* by the one-step prediction error of the model,
      ``max(|dvx|, |dvy|, |domega|/2) > kick_threshold``: a kick starts a
      converged solve (``max_iter``) from each of ``guesses`` (``"reference"``
      controls, the ``"shifted"`` previous plan, ``"hover"`` thrust, the
      ``"tvlqr"`` closed loop on the model), the cheapest kept; with ``warmup``
      (a dict ``Q, Q_late, deadline_steps, max_iter``) the guesses are first
      solved on that better-conditioned problem and its optimum starts the
      final solve (continuation: the stiff deadline problem has poor local
      minima from the reference controls).  Otherwise the plan is re-solved
      every ``every`` steps from the measured state with ``warm_iter``
      iterations warm-started with the shifted plan (real-time iteration);
    * *thrust-gain (mass) estimate*: the plant's mass is unknown; from the
      measured velocity change, ``dv/dt + g e_y = b T n(theta)`` with
      ``b = 1/m``, ``b`` is estimated by exponentially forgetting least
      squares (factor ``forget``, kick steps excluded),
      ``bhat = sum T n.(dv/dt + g e_y) / sum T^2``; the planning model uses
      ``mhat = 1/bhat`` (clipped to [0.5, 2] x the model's) and its hover thrust;
      when ``mhat`` has moved by more than ``resolve_mass`` (relative) since the
      last converged solve, the converged solve is repeated (same deadline):
      the first kick arrives before the estimate has converged;
    * *model check* (``model_tol`` [rad/s], None = off): the exponentially
      weighted RMS (factor 0.95) of the one-step prediction error of the rate,
      ``omega+ = omega + dt r (u1 - u2) / I`` (mass-free: exact on the model
      whatever the mass), on the steps without a kick; after ``model_patience``
      consecutive steps above ``model_tol`` the plant is taken not to be the
      instant-thrust model the plans assume
      (motor lag, delay) and control passes, for good, to ``base``;
    * between re-plans the plan is tracked by TVLQR gains along it
      (:func:`controllers.ilqr.tracking_gains`, weights ``Q_track``,
      ``R_track``, terminal the stationary cost-to-go), and the wrench goes
      through the weighted allocation of :mod:`controllers.lqr`.

    Before the first solve and if a plan runs out, ``base`` (e.g. the
    :class:`TVLQRController`) is used.  ``info``: ``replan`` (1 on a solve
    step), ``iterations``, ``mass_estimate`` [kg], ``prediction_error``
    (the kick test's statistic), ``fallback`` (1 once handed to ``base``),
    ``solve_time`` [s].

    Args:
        base: fallback controller ``base(z, i)``.
        params: model parameters.
        z_des: ``[M, 6]`` desired states, ``u_ref: [M, 2]`` their thrusts (held beyond ``M``;
            give them one horizon past the run's end).
        Q, R: planning weights; Q_late: weights from the deadline on (``[6]`` or ``[6, 6]``);
        Q_track, R_track: tracking weights (default Q, R).
    """

    def __init__(self, base, params: PlanarParams, z_des, u_ref, Q, R, *, Q_track=None, R_track=None,
                 horizon: int = 100, every: int = 2, max_iter: int = 30, warm_iter: int = 3,
                 deadline_steps: int = 80, deadline_factor: float = 10.0, Q_late=None,
                 kick_threshold: float = 0.25, forget: float = 0.98, torque_weight: float = 3.95,
                 estimate_mass: bool = True, method: str = "euler", guesses=("reference",),
                 rtol: float = 1e-3, warmup=None, model_tol: float | None = None, model_patience: int = 20,
                 resolve_mass: float = np.inf):
        from .ilqr import PlanarModel

        self.base, self.p = base, params
        self.z_des, self.u_ref = np.asarray(z_des, float), np.asarray(u_ref, float)
        self.Q, self.R = np.asarray(Q, float), np.asarray(R, float)
        if Q_late is None:
            self.Q_late = self.Q * float(deadline_factor)
        else:
            Q_late = np.asarray(Q_late, float)
            self.Q_late = np.diag(Q_late) if Q_late.ndim == 1 else Q_late
        self.Q_track = self.Q if Q_track is None else np.asarray(Q_track, float)
        self.R_track = self.R if R_track is None else np.asarray(R_track, float)
        self.H, self.every, self.max_iter, self.warm_iter = int(horizon), int(every), int(max_iter), int(warm_iter)
        self.deadline_steps = int(deadline_steps)
        self.kick_threshold, self.forget = float(kick_threshold), float(forget)
        self.torque_weight, self.estimate_mass = torque_weight, estimate_mass
        self.method, self.rtol = method, float(rtol)
        self.model_tol, self.model_patience = model_tol, int(model_patience)
        self.resolve_mass = float(resolve_mass)
        unknown = set(guesses) - set(self.GUESSES)
        if not guesses or unknown:
            raise ValueError(f"RecoveryReplanner: guesses must be among {self.GUESSES}, got {guesses}")
        self.guesses = tuple(guesses)
        A, B = jacobians(self.z_des[0], self.u_ref[0], params, method)
        self.P_early = dlqr(A, B, self.Q, self.R).P
        self.P_plan = dlqr(A, B, self.Q_late, self.R).P
        self.warmup = None
        if warmup:
            w = dict(warmup)
            wQ = np.diag(np.asarray(w["Q"], float))
            wL = np.diag(np.asarray(w["Q_late"], float))
            self.warmup = dict(Q=wQ, Q_late=wL, deadline_steps=int(w["deadline_steps"]),
                               max_iter=int(w.get("max_iter", self.max_iter)),
                               P_early=dlqr(A, B, wQ, self.R).P, P_plan=dlqr(A, B, wL, self.R).P)
        self.P_track = dlqr(A, B, self.Q_track, self.R_track).P
        self._model_cls = PlanarModel
        self.reset()

    def reset(self):
        self.plan = None          # (start step, zs [H+1, 6], us [H, 2], K [H, 2, 6])
        self.prev = None          # (z, u) of the last call
        self.i_kick = 0
        self.b_num = self.b_den = 0.0
        self.mass_estimate = self.p.mass
        self.pe_ms, self.pe_count, self.fallback = 0.0, 0, False
        self.m_plan = self.p.mass      # the mass of the last converged solve
        self.info = {"replan": 0.0, "iterations": 0.0, "mass_estimate": self.p.mass, "prediction_error": 0.0,
                     "rate_error": 0.0, "fallback": 0.0, "solve_time": 0.0}
        if hasattr(self.base, "reset"):
            self.base.reset()

    def _window(self, i, n):
        idx = np.arange(i, i + n)
        return (self.z_des[np.minimum(idx, len(self.z_des) - 1)],
                self.u_ref[np.minimum(idx, len(self.u_ref) - 1)])

    def _update_estimate(self, z):
        zp, up = self.prev
        T = float(up[0] + up[1])
        n = np.array([-np.sin(zp[TH]), np.cos(zp[TH])])
        acc = (z[[1, 3]] - zp[[1, 3]]) / self.p.dt + np.array([0.0, self.p.gravity])
        self.b_num = self.forget * self.b_num + T * float(n @ acc)
        self.b_den = self.forget * self.b_den + T * T
        if self.b_den > 1.0 and self.b_num > 0:
            self.mass_estimate = float(np.clip(self.b_den / self.b_num, 0.5 * self.p.mass, 2.0 * self.p.mass))

    GUESSES = ("reference", "shifted", "hover", "tvlqr")

    def _guess(self, name, z, i, ur, model):
        """Initial controls ``[H, 2]`` for the converged solve after a kick."""
        H = len(ur)
        if name == "reference":
            return ur.copy()
        if name == "hover":
            return np.full((H, 2), 0.5 * model.params.mass * model.params.gravity)
        if name == "shifted":
            if self.plan is None or i - self.plan[0] >= len(self.plan[2]):
                return None
            us = self.plan[2][i - self.plan[0]:]
            return np.vstack([us, ur[len(us):]])[:H]
        # "tvlqr": the closed loop of the TVLQR gains along the reference on the planning model
        zr = self._window(i, H + 1)[0]
        K = self._ref_gains(i, H)
        us, zk = np.empty((H, 2)), np.asarray(z, float)
        for n in range(H):
            u = ur[n] + K[n] @ state_error(zk, zr[n])
            us[n] = allocate_weighted(u[0] + u[1], self.p.arm * (u[0] - u[1]), self.p, self.torque_weight)
            zk = discrete_step(zk, us[n], model.params, self.method)
        return us

    def _ref_gains(self, i, H):
        from .ilqr import tracking_gains

        zr, ur = self._window(i, H + 1)
        return tracking_gains(self._model_cls(self.p, self.method), zr, ur[:H], self.Q_track, self.R_track,
                              QN=self.P_track)

    def _cost(self, i, H, pm, Q_early, Q_late, deadline_steps, P_early, P_late):
        from quadsim.costs import QuadraticCost

        zr, ur = self._window(i, H + 1)
        ur = ur[:H] * (pm.mass / self.p.mass)
        Q = np.broadcast_to(Q_early, (H + 1, NX, NX)).copy()
        late = (i + np.arange(H + 1) - self.i_kick) >= deadline_steps
        Q[late] = Q_late
        Q[-1] = P_late if late[-1] else P_early
        return QuadraticCost(Q=Q, z_ref=zr, R=np.broadcast_to(self.R, (H, 2, 2)).copy(), u_ref=ur)

    def _solve(self, z, i, warm):
        from .ilqr import ilqr, tracking_gains

        H = self.H
        pm = self.p.replace(mass=self.mass_estimate) if self.estimate_mass else self.p
        model = self._model_cls(pm, self.method)
        cost = self._cost(i, H, pm, self.Q, self.Q_late, self.deadline_steps, self.P_early, self.P_plan)
        if warm is not None:
            res = ilqr(model, cost, z, warm, max_iter=self.warm_iter, rtol=self.rtol)
            iters = res.iterations
        else:
            w = self.warmup
            pre = cost if w is None else self._cost(i, H, pm, w["Q"], w["Q_late"], w["deadline_steps"],
                                                    w["P_early"], w["P_plan"])
            res, iters = None, 0
            for name in self.guesses:
                g = self._guess(name, z, i, cost.u_ref, model)
                if g is None:       # no previous plan to shift
                    if res is not None or name != self.guesses[-1]:
                        continue
                    g = cost.u_ref.copy()
                r = ilqr(model, pre, z, g, max_iter=self.max_iter if w is None else w["max_iter"], rtol=self.rtol)
                iters += r.iterations
                if res is None or r.cost < res.cost:
                    res = r
            if w is not None:
                res = ilqr(model, cost, z, res.us, max_iter=self.max_iter, rtol=self.rtol)
                iters += res.iterations
        K = tracking_gains(model, res.zs, res.us, self.Q_track, self.R_track, QN=self.P_track)
        self.plan = (i, res.zs, res.us, K)
        return iters

    def __call__(self, z, i):
        import time

        t0 = time.perf_counter()
        z = np.asarray(z, float)
        if not np.all(np.isfinite(z)):
            z = self._window(i, 1)[0][0].copy()
        first = i == 0 or self.prev is None
        kicked = False
        miss = rate_miss = 0.0
        if self.prev is not None:
            zp = discrete_step(self.prev[0], self.prev[1], self.p.replace(mass=self.mass_estimate), self.method)
            miss = kick_size(z, zp)
            rate_miss = abs(z[5] - zp[5])
            kicked = miss > self.kick_threshold
            if not kicked and self.estimate_mass:
                self._update_estimate(z)
            if not kicked and self.model_tol is not None:
                # model check: the plans assume thrust that acts at once; a plant whose
                # one-step prediction error stays large (motor lag, delay) gets the tracker
                self.pe_ms = 0.95 * self.pe_ms + 0.05 * rate_miss * rate_miss
                self.pe_count = self.pe_count + 1 if np.sqrt(self.pe_ms) > self.model_tol else 0
                if self.pe_count >= self.model_patience and not self.fallback:
                    self.fallback, self.plan = True, None
        iters, solved = 0, False
        if self.fallback:
            u = np.asarray(self.base(z, i), float)
            self.prev = (z, u)
            self.info = {"replan": 0.0, "iterations": 0.0, "mass_estimate": self.mass_estimate,
                         "prediction_error": miss, "rate_error": rate_miss, "fallback": 1.0,
                         "solve_time": time.perf_counter() - t0}
            return u
        stale = abs(self.mass_estimate - self.m_plan) > self.resolve_mass * self.m_plan
        if kicked or first or stale:
            # the start is no kick: there every stage is past its deadline (plain tracking);
            # a mass estimate that moved since the last converged solve re-solves it (same deadline)
            if kicked or first:
                self.i_kick = i if kicked else i - self.deadline_steps
            self.m_plan = self.mass_estimate
            iters, solved = self._solve(z, i, None), True
        elif self.plan is not None and self.every and (i - self.plan[0]) % self.every == 0:
            j = i - self.plan[0]
            if j < len(self.plan[2]):
                warm = np.vstack([self.plan[2][j:], np.repeat(self.plan[2][-1:], j, axis=0)])
                iters, solved = self._solve(z, i, warm), True
        if self.plan is not None and i - self.plan[0] < len(self.plan[2]):
            j = i - self.plan[0]
            _, zs, us, K = self.plan
            u = us[j] + K[j] @ state_error(z, zs[j])
            u = allocate_weighted(u[0] + u[1], self.p.arm * (u[0] - u[1]), self.p, self.torque_weight)
            u = np.clip(u, self.p.u_min, self.p.u_max)   # the allocation's roundoff (1e-16)
        else:
            self.plan = None
            u = np.asarray(self.base(z, i), float)
        self.prev = (z, u)
        self.info = {"replan": float(solved), "iterations": float(iters), "mass_estimate": self.mass_estimate,
                     "prediction_error": miss, "rate_error": rate_miss, "fallback": 0.0,
                     "solve_time": time.perf_counter() - t0}
        return u
