r"""Iterative LQR with control limits, and the controller that executes its plan.

Problem (``N`` steps, discrete model ``F``, quadratic cost ``J`` of
:mod:`quadsim.costs`)::

    min_{u_0..u_{N-1}}  J(z, u)
    s.t.  z_{n+1} = F(z_n, u_n),  z_0 given,  u_min <= u_n <= u_max.

Each iteration (Gauss-Newton iLQR; the cost is exactly quadratic):

1. Linearize ``F`` along the current rollout: ``A_n = dF/dz``, ``B_n = dF/du``.
2. Backward pass (:func:`controllers.riccati.backward_pass`, the one shared
   with TVLQR) on ``dz_{n+1} = A_n dz_n + B_n du_n`` with the cost's expansion,
   ``Q_uu + reg I`` and the box ``u_min - u_n <= du_n <= u_max - u_n``
   (control-limited DDP: ``k_n`` solves a box QP, clamped rows of ``K_n`` are 0).
3. Forward pass on the nonlinear model (the course's line search)::

       u_n = clip(u_n_old + alpha k_n + K_n (z_n - z_n_old), u_min, u_max),

   ``alpha = 1, 1/2, 1/4, ...`` until the cost decreases; below ``alpha_min``
   (0.01) the step is rejected, ``reg`` grows and the pass is repeated.
4. Accepted steps shrink ``reg`` (Levenberg-Marquardt schedule of Tassa et al.).

Stopping: after an accepted full step (``alpha = 1``) whose relative cost
decrease ``(J_old - J) / J_old < rtol`` (a small decrease from a shortened
step only says the step was short); after any iteration whose gradient
measure ``mean_n max_i |k_n,i| / (|u_n,i| + 1) < gtol`` (the feedforward
step of the backward pass, which vanishes at a constrained stationary
point); after a rejected step whose predicted decrease
``-(d1 + d2) < rtol J``.  Otherwise ``max_iter``, or a line search failing
with ``reg > reg_max`` (``LINE_SEARCH_FAILED``).

The model's forward rollout and closed-loop forward pass are written with
Python scalars (for ``N = 1000`` with 6 states, per-step numpy calls would
cost more than the arithmetic); the Jacobians are batched numpy.  With numba
installed (the optional ``fast`` extra) the rollout and the backward pass run
as compiled loops with the same arithmetic (``QUADSIM_NO_NUMBA=1`` turns them
off); the tests check both paths against plain references.
"""

from __future__ import annotations

import enum
import math
import time
from dataclasses import dataclass, field, replace

import numpy as np

from quadsim.params import PlanarParams
from quadsim.planar import jacobians as planar_jacobians

from .riccati import NotPositiveDefinite, backward_pass
from .riccati import _nb  # numba, or None (the optional ``fast`` extra)

__all__ = ["Status", "IterationRecord", "ILQRResult", "PlanarModel", "ilqr", "ilqr_continuation",
           "tracking_gains", "ReplanningTracker",
           "PlanTracker"]


class Status(enum.Enum):
    """Why :func:`ilqr` stopped."""

    CONVERGED_COST = "relative cost decrease of a full step below rtol"
    CONVERGED_GRADIENT = "feedforward gradient measure below gtol"
    CONVERGED_PREDICTED = "predicted decrease below rtol * cost"
    MAX_ITERATIONS = "max_iter reached"
    LINE_SEARCH_FAILED = "no decrease even with reg > reg_max"

    @property
    def converged(self) -> bool:
        return self.name.startswith("CONVERGED")


@dataclass(frozen=True)
class IterationRecord:
    """One iLQR iteration.

    Attributes:
        iteration: 1-based index.
        cost: cost after the iteration (unchanged if rejected).
        alpha: accepted step size (0 if rejected).
        reg: regularization used in the backward pass.
        expected: predicted decrease ``-(alpha d1 + alpha^2 d2)`` for the accepted alpha.
        gradient: the gradient measure (see the module docstring).
        clamped: number of (step, control) pairs on a bound in the backward pass.
        time: wall time of the iteration [s].
        stage: index of the cost in a continuation (:func:`ilqr_continuation`), else 0.
    """

    iteration: int
    cost: float
    alpha: float
    reg: float
    expected: float
    gradient: float
    clamped: int
    time: float
    stage: int = 0


@dataclass(frozen=True)
class ILQRResult:
    """The plan and how it was found.

    Attributes:
        status: a :class:`Status`.
        zs: ``[N + 1, nx]`` planned states (the model's rollout of ``us``).
        us: ``[N, nu]`` planned controls, inside ``[u_min, u_max]``.
        K: ``[N, nu, nx]`` the last backward pass's feedback gains.
        k: ``[N, nu]`` the last backward pass's feedforward terms.
        cost: final cost.
        costs: ``[iterations + 1]`` cost before the first and after each iteration.
        iterations: number of iterations run.
        solve_time: wall time [s].
        log: one :class:`IterationRecord` per iteration.
        zs_init, us_init: the initial rollout and guess.
        stage_iterations: iterations per stage of a continuation (one entry for :func:`ilqr`).
    """

    status: Status
    zs: np.ndarray
    us: np.ndarray
    K: np.ndarray
    k: np.ndarray
    cost: float
    costs: np.ndarray
    iterations: int
    solve_time: float
    log: tuple[IterationRecord, ...] = field(repr=False)
    zs_init: np.ndarray = field(repr=False)
    us_init: np.ndarray = field(repr=False)
    stage_iterations: tuple[int, ...] = ()

    @property
    def converged(self) -> bool:
        return self.status.converged


class PlanarModel:
    """The planar quadrotor's discrete model, for :func:`ilqr`.

    Args:
        params: the model's :class:`~quadsim.params.PlanarParams`.
        method: ``"euler"`` (the seeds' discretization, default) or ``"rk4"``.
        compiled: run the forward rollouts as a numba kernel when numba is
            installed (same arithmetic as the Python loop); False forces Python.
    """

    nx, nu = 6, 2

    def __init__(self, params: PlanarParams, method: str = "euler", *, compiled: bool = True):
        if method not in ("euler", "rk4"):
            raise ValueError(f"unknown integrator {method!r}; valid: ['euler', 'rk4']")
        self.params = params
        self.method = method
        self.u_min, self.u_max = float(params.u_min), float(params.u_max)
        self._memo = None  # (K, k, zs_old, us_old) of the last forward pass, prepared
        self.compiled = compiled

    def jacobians(self, zs: np.ndarray, us: np.ndarray):
        """``A [N, 6, 6]``, ``B [N, 6, 2]`` of the discrete step at ``zs: [N, 6]``, ``us: [N, 2]``."""
        return planar_jacobians(zs, us, self.params, self.method)

    def rollout(self, z0, us) -> np.ndarray:
        """``[N + 1, 6]`` states from ``z0`` under the open-loop ``us: [N, 2]``."""
        N = len(us)
        zeros = np.zeros((N, 2, 6))
        return self.policy_rollout(z0, np.zeros((N + 1, 6)), np.asarray(us, float), zeros,
                                   np.zeros((N, 2)), 0.0, clip=False)[0]

    def policy_rollout(self, z0, zs_old, us_old, K, k, alpha: float, *, clip: bool = True):
        """Forward pass ``u_n = clip(u_old + alpha k + K (z - z_old))``; returns ``(zs, us)``."""
        p = self.params
        dt, m, g, c_om = p.dt, p.mass, p.gravity, p.arm / p.inertia
        h, h6 = 0.5 * dt, dt / 6.0
        lo, hi = (self.u_min, self.u_max) if clip else (-math.inf, math.inf)
        sin, cos = math.sin, math.cos
        rk4 = self.method == "rk4"
        # u = (u_old - K z_old) + alpha k + K z.  The line search calls this with the
        # same K, k for several alphas: prepare them once.
        memo = self._memo
        if memo is None or memo[0] is not K or memo[1] is not k or memo[2] is not zs_old \
                or memo[3] is not us_old:
            base = us_old - np.einsum("nij,nj->ni", K, zs_old[:-1])
            memo = self._memo = (K, k, zs_old, us_old, None, base, None)
        kernel = _rollout_kernel() if self.compiled else None
        if kernel is not None:
            return kernel(np.asarray(z0, float), memo[5], np.ascontiguousarray(k, dtype=float),
                          np.ascontiguousarray(K, dtype=float), float(alpha), lo, hi, dt, m, g, c_om, rk4)
        if memo[4] is None:
            memo = self._memo = (K, k, zs_old, us_old, K.tolist(), memo[5].tolist(), k.tolist())
        _, _, _, _, Kl, base, kl = memo
        x, vx, y, vy, th, om = (float(v) for v in z0)
        zs = [(x, vx, y, vy, th, om)]
        us = []
        for (K1, K2), (b1, b2), (k1, k2) in zip(Kl, base, kl):
            u1 = b1 + alpha * k1 + K1[0] * x + K1[1] * vx + K1[2] * y + K1[3] * vy + K1[4] * th + K1[5] * om
            u2 = b2 + alpha * k2 + K2[0] * x + K2[1] * vx + K2[2] * y + K2[3] * vy + K2[4] * th + K2[5] * om
            u1 = lo if u1 < lo else (hi if u1 > hi else u1)
            u2 = lo if u2 < lo else (hi if u2 > hi else u2)
            us.append((u1, u2))
            a = (u1 + u2) / m
            al = c_om * (u1 - u2)
            if rk4:
                # Stages of f(z) = (vx, -a sin th, vy, a cos th - g, om, al); al, a constant.
                ax1, ay1 = -a * sin(th), a * cos(th) - g
                th2, vx2, vy2 = th + h * om, vx + h * ax1, vy + h * ay1
                om2 = om + h * al
                ax2, ay2 = -a * sin(th2), a * cos(th2) - g
                th3, vx3, vy3 = th + h * om2, vx + h * ax2, vy + h * ay2
                om3 = om2
                ax3, ay3 = -a * sin(th3), a * cos(th3) - g
                th4, vx4, vy4 = th + dt * om3, vx + dt * ax3, vy + dt * ay3
                om4 = om + dt * al
                ax4, ay4 = -a * sin(th4), a * cos(th4) - g
                x += h6 * (vx + 2.0 * vx2 + 2.0 * vx3 + vx4)
                y += h6 * (vy + 2.0 * vy2 + 2.0 * vy3 + vy4)
                th += h6 * (om + 2.0 * om2 + 2.0 * om3 + om4)
                vx += h6 * (ax1 + 2.0 * ax2 + 2.0 * ax3 + ax4)
                vy += h6 * (ay1 + 2.0 * ay2 + 2.0 * ay3 + ay4)
                om += dt * al
            else:
                x, vx, y, vy, th, om = (x + dt * vx, vx - dt * a * sin(th), y + dt * vy,
                                        vy + dt * (a * cos(th) - g), th + dt * om, om + dt * al)
            zs.append((x, vx, y, vy, th, om))
        return np.array(zs), np.array(us)


def _rollout_kernel():
    """The forward pass as one numba-compiled loop (None without numba)."""
    return _rollout_compiled if _nb is not None else None


if _nb is not None:
    @_nb.njit(cache=True)
    def _rollout_compiled(z0, base, k, K, alpha, lo, hi, dt, m, g, c_om, rk4):
        N = base.shape[0]
        zs = np.empty((N + 1, 6))
        us = np.empty((N, 2))
        x, vx, y, vy, th, om = z0[0], z0[1], z0[2], z0[3], z0[4], z0[5]
        zs[0] = z0
        h, h6 = 0.5 * dt, dt / 6.0
        for n in range(N):
            u1 = base[n, 0] + alpha * k[n, 0] + (K[n, 0, 0] * x + K[n, 0, 1] * vx + K[n, 0, 2] * y
                                                 + K[n, 0, 3] * vy + K[n, 0, 4] * th + K[n, 0, 5] * om)
            u2 = base[n, 1] + alpha * k[n, 1] + (K[n, 1, 0] * x + K[n, 1, 1] * vx + K[n, 1, 2] * y
                                                 + K[n, 1, 3] * vy + K[n, 1, 4] * th + K[n, 1, 5] * om)
            u1 = lo if u1 < lo else (hi if u1 > hi else u1)
            u2 = lo if u2 < lo else (hi if u2 > hi else u2)
            us[n, 0] = u1
            us[n, 1] = u2
            a = (u1 + u2) / m
            al = c_om * (u1 - u2)
            if rk4:
                ax1, ay1 = -a * np.sin(th), a * np.cos(th) - g
                th2, vx2, vy2 = th + h * om, vx + h * ax1, vy + h * ay1
                om2 = om + h * al
                ax2, ay2 = -a * np.sin(th2), a * np.cos(th2) - g
                th3, vx3, vy3 = th + h * om2, vx + h * ax2, vy + h * ay2
                om3 = om2
                ax3, ay3 = -a * np.sin(th3), a * np.cos(th3) - g
                th4, vx4, vy4 = th + dt * om3, vx + dt * ax3, vy + dt * ay3
                om4 = om + dt * al
                ax4, ay4 = -a * np.sin(th4), a * np.cos(th4) - g
                x += h6 * (vx + 2.0 * vx2 + 2.0 * vx3 + vx4)
                y += h6 * (vy + 2.0 * vy2 + 2.0 * vy3 + vy4)
                th += h6 * (om + 2.0 * om2 + 2.0 * om3 + om4)
                vx += h6 * (ax1 + 2.0 * ax2 + 2.0 * ax3 + ax4)
                vy += h6 * (ay1 + 2.0 * ay2 + 2.0 * ay3 + ay4)
                om += dt * al
            else:
                x, vx, y, vy, th, om = (x + dt * vx, vx - dt * a * np.sin(th), y + dt * vy,
                                        vy + dt * (a * np.cos(th) - g), th + dt * om, om + dt * al)
            zs[n + 1, 0] = x
            zs[n + 1, 1] = vx
            zs[n + 1, 2] = y
            zs[n + 1, 3] = vy
            zs[n + 1, 4] = th
            zs[n + 1, 5] = om
        return zs, us




def ilqr(model, cost, z0, us_init, *, max_iter: int = 300, rtol: float = 1e-4, gtol: float = 1e-5,
         alpha_min: float = 0.01, reg_init: float = 0.0, reg_min: float = 1e-6,
         reg_max: float = 1e8, reg_factor: float = 1.6, box: bool = True) -> ILQRResult:
    """Solve the problem of the module docstring from the initial guess ``us_init``.

    Args:
        model: provides ``u_min, u_max, rollout(z0, us), policy_rollout(...),
            jacobians(zs, us)`` (e.g. :class:`PlanarModel`).
        cost: a :class:`quadsim.costs.QuadraticCost` (``value``, ``quadratize``).
        z0: ``[nx]`` initial state.
        us_init: ``[N, nu]`` initial controls (clipped into the bounds).
        max_iter: iteration limit.
        rtol: relative cost decrease (and predicted decrease) tolerance.
        gtol: gradient-measure tolerance.
        alpha_min: the line search gives up below this step (the course: 0.01).
        reg_init, reg_min, reg_max, reg_factor: Levenberg-Marquardt schedule on
            ``Q_uu`` (Tassa, Erez and Todorov 2012: the factor grows by
            ``reg_factor`` squared on failure, shrinks on success; below
            ``reg_min`` it is 0).
        box: bound ``du`` in the backward pass (control-limited DDP, default);
            False leaves the limits to the forward pass's clipping alone (for
            comparison: the plan is still feasible, but the gains ignore them).
    """
    t0 = time.perf_counter()
    lo, hi = model.u_min, model.u_max
    us = np.clip(np.asarray(us_init, float), lo, hi)
    if us.shape != cost.u_ref.shape:
        raise ValueError(f"us_init must have shape {cost.u_ref.shape} (the cost's [N, nu]), got {us.shape}")
    if not np.all(np.isfinite(us)):
        raise ValueError("us_init must be finite")
    us_init = us.copy()
    zs = model.rollout(z0, us)
    zs_init = zs.copy()
    J = cost.value(zs, us)
    costs = [J]
    log: list[IterationRecord] = []
    reg, dreg = reg_init, 1.0
    status = Status.MAX_ITERATIONS
    bp = None
    it = 0
    while it < max_iter:
        ti = time.perf_counter()
        A, B = model.jacobians(zs[:-1], us)
        Qs, q, R, r, QN, qN = cost.quadratize(zs, us)
        while True:
            try:
                bp = backward_pass(A, B, Qs, q, R, r, QN, qN, reg=reg, du_lo=lo - us if box else None,
                                   du_hi=hi - us if box else None)
                break
            except NotPositiveDefinite:
                dreg = max(dreg * reg_factor, reg_factor)
                reg = max(reg * dreg, reg_min)
                if reg > reg_max:
                    raise
        it += 1
        d1, d2 = bp.expected_decrease
        grad = float(np.mean(np.max(np.abs(bp.k) / (np.abs(us) + 1.0), axis=1)))
        alpha = 1.0
        accepted = False
        while alpha >= alpha_min:
            zs_new, us_new = model.policy_rollout(z0, zs, us, bp.K, bp.k, alpha)
            J_new = cost.value(zs_new, us_new)
            if J_new < J:
                accepted = True
                break
            alpha *= 0.5
        if accepted:
            rel = (J - J_new) / max(abs(J), 1e-300)
            expected = -(alpha * d1 + alpha * alpha * d2)
            zs, us, J = zs_new, us_new, J_new
            dreg = min(dreg / reg_factor, 1.0 / reg_factor)
            reg = reg * dreg if reg * dreg > reg_min else 0.0
            log.append(IterationRecord(it, J, alpha, reg, expected, grad, int(bp.clamped.sum()),
                                       time.perf_counter() - ti))
            costs.append(J)
            if rel < rtol and alpha == 1.0:
                status = Status.CONVERGED_COST
                break
            if grad < gtol:
                status = Status.CONVERGED_GRADIENT
                break
        else:
            log.append(IterationRecord(it, J, 0.0, reg, 0.0, grad, int(bp.clamped.sum()),
                                       time.perf_counter() - ti))
            costs.append(J)
            if grad < gtol:
                status = Status.CONVERGED_GRADIENT
                break
            if -(d1 + d2) < rtol * abs(J):
                status = Status.CONVERGED_PREDICTED
                break
            dreg = max(dreg * reg_factor, reg_factor)
            reg = max(reg * dreg, reg_min)
            if reg > reg_max:
                status = Status.LINE_SEARCH_FAILED
                break
    K = np.zeros(us.shape + (zs.shape[1],)) if bp is None else bp.K
    k = np.zeros_like(us) if bp is None else bp.k
    return ILQRResult(status=status, zs=zs, us=us, K=K, k=k, cost=J, costs=np.array(costs),
                      iterations=it, solve_time=time.perf_counter() - t0, log=tuple(log),
                      zs_init=zs_init, us_init=us_init, stage_iterations=(it,))


def ilqr_continuation(model, costs, z0, us_init, *, stage_rtol: float = 1e-2,
                      stage_max_iter: int = 15, **options) -> ILQRResult:
    """Solve ``costs[-1]`` by :func:`ilqr`, warm-started through the easier ``costs[:-1]``.

    A penalty continuation: the earlier costs are typically the same waypoint
    cost with smaller waypoint weights, whose solution is nearer the initial
    guess and whose LQ models hold over larger steps; each stage stops at
    ``stage_rtol`` or ``stage_max_iter`` and hands its controls on.  The last
    stage runs with ``options`` (the stopping rules of :func:`ilqr`).

    Returns the last stage's :class:`ILQRResult` with every stage's iterations
    in ``log`` (``IterationRecord.stage``), ``costs`` (each stage's own
    objective: monotone within a stage, not across), ``iterations``
    (the total), ``solve_time`` (the total) and ``stage_iterations``.
    """
    t0 = time.perf_counter()
    us = np.asarray(us_init, float)
    log, costs_all, per_stage = [], [], []
    first = None
    for s, cost in enumerate(costs):
        last = s == len(costs) - 1
        opts = dict(options) if last else {**options, "rtol": stage_rtol, "max_iter": stage_max_iter}
        res = ilqr(model, cost, z0, us, **opts)
        first = first or res
        offset = len(log)
        log.extend(replace(r, iteration=r.iteration + offset, stage=s) for r in res.log)
        costs_all.extend(res.costs if s == 0 else res.costs[1:])
        per_stage.append(res.iterations)
        us = res.us
    return replace(res, costs=np.array(costs_all), log=tuple(log), iterations=len(log),
                   solve_time=time.perf_counter() - t0, zs_init=first.zs_init,
                   us_init=first.us_init, stage_iterations=tuple(per_stage))


def tracking_gains(model, zs: np.ndarray, us: np.ndarray, Q, R, QN=None) -> np.ndarray:
    """TVLQR gains ``K [N, nu, nx]`` along a plan, for weights ``Q [nx, nx]``, ``R [nu, nu]``.

    The deviation problem ``dz_{n+1} = A_n dz_n + B_n du_n`` with cost
    ``sum dz'Q dz + du'R du + dz_N'Q_N dz_N`` (``Q_N`` defaults to ``Q``),
    solved by the shared backward pass; executing ``u = u_n + K_n (z - z_n)``.
    """
    N, nx = len(us), zs.shape[1]
    nu = us.shape[1]
    A, B = model.jacobians(zs[:-1], us)
    Q = np.asarray(Q, float)
    R = np.asarray(R, float)
    QN = Q if QN is None else np.asarray(QN, float)
    bp = backward_pass(A, B, np.broadcast_to(Q, (N, nx, nx)), np.zeros((N, nx)),
                       np.broadcast_to(R, (N, nu, nu)), np.zeros((N, nu)), QN, np.zeros(nx))
    return bp.K


class PlanTracker:
    """Executes a plan with time-varying feedback: ``u = clip(u_n + K_n (z - z_n))``.

    Beyond the plan's end the last gains hold the last planned state with the
    control that holds it (``u_hold``, default the last planned control).

    Args:
        zs: ``[N + 1, nx]`` planned states; us: ``[N, nu]`` planned controls.
        K: ``[N, nu, nx]`` feedback gains.
        u_min, u_max: thrust limits [N].
        u_hold: ``[nu]`` control after the plan's end.
    """

    def __init__(self, zs, us, K, u_min: float, u_max: float, *, u_hold=None):
        self.zs = np.asarray(zs, float)
        self.us = np.asarray(us, float)
        self.K = np.asarray(K, float)
        self.u_min, self.u_max = u_min, u_max
        self.u_hold = self.us[-1] if u_hold is None else np.asarray(u_hold, float)
        self.info = {"deviation": 0.0, "saturated": 0.0}

    def __call__(self, z, i):
        N = len(self.us)
        z = np.asarray(z, float)
        if i < N:
            dz = z - self.zs[i]
            u = self.us[i] + self.K[i] @ dz
        else:
            dz = z - self.zs[N]
            u = self.u_hold + self.K[N - 1] @ dz
        uc = np.clip(u, self.u_min, self.u_max)
        self.info["deviation"] = float(math.hypot(dz[0], dz[2]))
        self.info["saturated"] = float(np.count_nonzero(uc != u))
        return uc


class ReplanningTracker(PlanTracker):
    """A :class:`PlanTracker` that re-plans the rest of the task when it is pushed off its plan.

    When the position is more than ``threshold`` [m] (or theta more than
    ``angle_threshold`` [rad]) off the current plan, and at least
    ``min_interval`` steps after the last re-plan, it runs :func:`ilqr` on the
    remaining steps ``i..N`` of ``cost`` from the measured state, warm-started
    with the controls of the tracker's own closed-loop rollout of the old plan
    from that state (``max_iter`` iterations at most), and
    recomputes the TVLQR gains on the new remainder.  ``info`` reports
    ``replans`` (the count so far) and ``replan_time`` [s] of the step.

    Args:
        model: the planning model (see :func:`ilqr`).
        cost: the full task's :class:`quadsim.costs.QuadraticCost`.
        zs, us, K: the initial plan and its gains (as :class:`PlanTracker`).
        Q_track, R_track: TVLQR weights for the gains after a re-plan.
    """

    def __init__(self, model, cost, zs, us, K, Q_track, R_track, *, u_hold=None,
                 threshold: float = 0.02, angle_threshold: float = 0.05, min_interval: int = 20,
                 max_iter: int = 10, rtol: float = 1e-3):
        super().__init__(zs, us, K, model.u_min, model.u_max, u_hold=u_hold)
        self.zs, self.us, self.K = self.zs.copy(), self.us.copy(), self.K.copy()
        self.model, self.cost = model, cost
        self.Q_track, self.R_track = Q_track, R_track
        self.threshold, self.angle_threshold = threshold, angle_threshold
        self.min_interval, self.max_iter, self.rtol = min_interval, max_iter, rtol
        self._last = -min_interval
        self.info.update({"replans": 0.0, "replan_time": 0.0})

    def __call__(self, z, i):
        N = len(self.us)
        self.info["replan_time"] = 0.0
        if i < N - 1 and i - self._last >= self.min_interval:
            dz = np.asarray(z, float) - self.zs[i]
            if math.hypot(dz[0], dz[2]) > self.threshold or abs(dz[4]) > self.angle_threshold:
                t0 = time.perf_counter()
                # Warm start: what the tracker itself would do from here (the open-loop
                # remainder of the old plan would diverge from a pushed state).
                _, guess = self.model.policy_rollout(z, self.zs[i:], self.us[i:], self.K[i:],
                                                     np.zeros_like(self.us[i:]), 0.0)
                res = ilqr(self.model, self.cost.tail(i), z, guess, max_iter=self.max_iter,
                           rtol=self.rtol)
                self.zs[i:] = res.zs
                self.us[i:] = res.us
                self.K[i:] = tracking_gains(self.model, res.zs, res.us, self.Q_track, self.R_track)
                self._last = i
                self.info["replans"] += 1
                self.info["replan_time"] = time.perf_counter() - t0
        return super().__call__(z, i)
