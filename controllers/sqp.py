r"""SQP for discrete-time optimal control problems, with ProxSuite QPs and a filter line search.

Problem (any ``nx``, ``nu``; horizon ``N``; stages ``k = 0..N``)::

    min_{z, u}  J(z, u) = sum_{k=0}^{N} 1/2 (z_k - zr_k)' Q_k (z_k - zr_k) + q_k' z_k
                        + sum_{k=0}^{N-1} 1/2 (u_k - ur_k)' R_k (u_k - ur_k) + r_k' u_k
                        + sum_{soft rows i} rho_i v_i + eps/2 v_i^2,
                              v_i = max(0, lo_i - g_i, g_i - hi_i)
    s.t.  z_0 = x0,   z_{k+1} = f(z_k, u_k, k)                      (k < N)
          z_lo_k <= z_k <= z_hi_k  (k >= 1),   u_lo_k <= u_k <= u_hi_k
          lo <= g(z_k, u_k, k) <= hi    for each StageConstraint and k in its stages

``g`` may be linear (:meth:`StageConstraint.linear`) or nonlinear with a
Jacobian (:meth:`StageConstraint.nonlinear`: ``c(z, u, k) <= 0``).  Equal
lower and upper bounds are equalities (e.g. ``z_lo[N] = z_hi[N] = target``).
A constraint with ``soft=rho`` is an exact L1 penalty: it enters the QP with
a slack ``s >= 0`` and cost ``rho s + eps/2 s^2``, so it can never make the QP
infeasible; for ``rho`` above its multiplier it is satisfied whenever it can be.
("Elastic" mode, the default: each QP is tried with the soft rows hard first and
the slacks are added only if that QP fails or a soft multiplier reaches ``rho``;
same answer, far fewer ProxSuite iterations.)
The decision vector is the seed-000 stacking ``y = [z_0, u_0, z_1, u_1, ...]``
(multiple shooting: states are variables and the dynamics are constraints).

**Iteration.**  At the iterate ``(z, u)`` the dynamics and constraints are
linearized (``A_k, B_k`` from the user's Jacobians, defects
``c_k = f(z_k, u_k, k) - z_{k+1}``) and the QP of ``controllers/qp.py``
(condensed, ProxSuite dense; or stacked, ProxSuite sparse) gives the step
``(dz, du)`` and new multiplier estimates.  The QP Hessian is the cost Hessian
(exact for the cost; the constraint curvature is left out, i.e. Gauss-Newton,
which keeps every QP convex) unless ``OCP.dynamics_hessian`` and/or
``StageConstraint.hess`` are given: then the exact Lagrangian Hessian, with the
costates of the current multipliers, shifted to positive definite when it is
not.  A filter line search (Fletcher-Leyffer, in the form of Waechter and
Biegler 2005) on the pair (infeasibility ``theta`` = L1 norm of the initial
state error, defects and hard-constraint violations; objective ``phi = J``
including the soft penalties) chooses the step length, with the Armijo
condition when the step is a descent direction of ``phi`` and the point is
nearly feasible; a rejected full step gets one second-order correction, and
near feasibility a watchdog takes it tentatively (kept only if the next full
step improves on the point before it), which avoids the Maratos effect.
``max_iter=1``, ``line_search=False``, ``final_kkt=False``, ``check_kkt=False``
give the real-time iteration (one full Newton-type step per call).

**Convergence** is judged on the KKT residuals at the iterate with the
current multipliers ``mu`` (signed: positive on upper bounds)::

    stationarity  = || grad_u L ||_inf with the costates lam_N = dL/dz_N,
                    lam_k = gz_k + Gz_k' mu_k + A_k' lam_{k+1}, which solve the state
                    stationarity exactly (the reduced gradient of the Lagrangian)
    feasibility   = max(|z_0 - x0|, |defects|, hard-constraint violations)
    complementarity = max |mu_i| * (distance of row i to its active bound),
                    and for soft rows also (rho_i + eps v_i - |mu_i|) * v_i

with the tolerances ``SQPOptions.tol_stationarity`` (1e-6),
``tol_feasibility`` (1e-8) and ``tol_complementarity`` (1e-8).

API::

    ocp = OCP(dynamics, jacobians, cost, x0, u_lo=..., u_hi=..., z_lo=..., z_hi=...,
              constraints=(StageConstraint.linear(...), StageConstraint.nonlinear(...)))
    res = SQP(SQPOptions(...)).solve(ocp, z_init, u_init, duals=None)
    res.status, res.z, res.u, res.iterations, res.kkt, res.log, res.solve_time
    z, u, duals = res.shifted(dynamics)   # warm start of the next MPC problem

``dynamics(z [M, nx], u [M, nu], k [M]) -> [M, nx]`` and
``jacobians(z, u, k) -> (A [M, nx, nx], B [M, nx, nu])`` are batched over
stages (wrap a per-stage function with :func:`per_stage`).  A failed QP stops
the iteration with status ``QP_FAILED`` or ``INFEASIBLE``; the result then
holds the last accepted iterate, which is not a solution (``res.ok`` False).
"""

from __future__ import annotations

import enum
import time
from dataclasses import dataclass, field, replace
from typing import Callable

import numpy as np

from .qp import DenseQP, QPResult, QPStatus, condense, condensed_cost, condensed_gradient, free_response, stage_rows

__all__ = [
    "SQPStatus", "QuadraticCost", "StageConstraint", "OCP", "SQPOptions", "KKTResiduals",
    "IterationLog", "SQPResult", "SQP", "solve", "per_stage", "rotating_vector_ocp", "fd_dynamics_hessian",
]


class SQPStatus(enum.Enum):
    CONVERGED = "converged"
    MAX_ITER = "max_iter"
    QP_FAILED = "qp_failed"
    INFEASIBLE = "infeasible"
    LINE_SEARCH_FAILED = "line_search_failed"


STATUS_CODE = {s: i for i, s in enumerate(SQPStatus)}


def per_stage(fun: Callable) -> Callable:
    """Turn a per-stage ``fun(z [nx], u [nu], k) -> array or tuple`` into the batched form."""

    def batched(z, u, k):
        outs = [fun(z[i], u[i], int(k[i])) for i in range(len(k))]
        if isinstance(outs[0], tuple):
            return tuple(np.stack([o[j] for o in outs]) for j in range(len(outs[0])))
        return np.stack(outs)

    return batched


@dataclass(frozen=True)
class QuadraticCost:
    """``sum_k 1/2 |z_k - zr_k|_Q_k^2 + q_k'z_k + sum_k 1/2 |u_k - ur_k|_R_k^2 + r_k'u_k``.

    Attributes:
        Q: ``[N + 1, nx, nx]`` or diagonals ``[N + 1, nx]``.
        zref: ``[N + 1, nx]``.
        R: ``[N, nu, nu]`` or diagonals ``[N, nu]``.
        uref: ``[N, nu]``.
        q: ``[N + 1, nx]`` linear state terms (default zero).
        r: ``[N, nu]`` linear control terms (default zero).
    """

    Q: np.ndarray
    zref: np.ndarray
    R: np.ndarray
    uref: np.ndarray
    q: np.ndarray | None = None
    r: np.ndarray | None = None

    def __post_init__(self):
        for name in ("Q", "zref", "R", "uref"):
            object.__setattr__(self, name, np.asarray(getattr(self, name), dtype=float))
        N1, nx = self.zref.shape
        N, nu = self.uref.shape
        if N1 != N + 1:
            raise ValueError(f"zref must have N + 1 = {N + 1} rows, got {N1}")
        if self.Q.shape not in ((N1, nx), (N1, nx, nx)):
            raise ValueError(f"Q must be [{N1}, {nx}] or [{N1}, {nx}, {nx}], got {self.Q.shape}")
        if self.R.shape not in ((N, nu), (N, nu, nu)):
            raise ValueError(f"R must be [{N}, {nu}] or [{N}, {nu}, {nu}], got {self.R.shape}")
        object.__setattr__(self, "q", np.zeros((N1, nx)) if self.q is None else np.asarray(self.q, float))
        object.__setattr__(self, "r", np.zeros((N, nu)) if self.r is None else np.asarray(self.r, float))

    def _mul(self, M, e):
        return M * e if M.ndim == 2 else np.einsum("kij,kj->ki", M, e)

    def value(self, z, u) -> float:
        ez = z - self.zref
        eu = u - self.uref
        return float(0.5 * np.sum(ez * self._mul(self.Q, ez)) + np.sum(self.q * z)
                     + 0.5 * np.sum(eu * self._mul(self.R, eu)) + np.sum(self.r * u))

    def gradients(self, z, u):
        """``(dJ/dz [N + 1, nx], dJ/du [N, nu])``."""
        return (self._mul(self.Q, z - self.zref) + self.q,
                self._mul(self.R, u - self.uref) + self.r)


@dataclass(frozen=True)
class StageConstraint:
    """``lo <= g(z_k, u_k, k) <= hi`` for every ``k`` in ``stages``.

    Attributes:
        fun: ``(z [M, nx], u [M, nu], k [M]) -> [M, nc]``.  At stage ``N`` there is
            no control: ``u`` is passed as zeros and the ``u``-Jacobian is ignored.
        jac: ``(z, u, k) -> (Gz [M, nc, nx], Gu [M, nc, nu])``.
        stages: ``[M]`` stage indices in ``0..N`` (stage 0 constrains only ``u_0``
            in effect, since ``z_0`` is fixed).
        lo, hi: bounds broadcastable to ``[M, nc]`` (``-inf``/``inf`` for one-sided).
        soft: None (hard) or the L1 penalty weight ``rho > 0`` of a violation.
        name: for logs and errors.
        hess: optional ``(z, u, k, mu [M, nc]) -> (Hzz [M, nx, nx], Hzu [M, nx, nu],
            Huu [M, nu, nu])``, second derivatives of ``mu' g``; used in the exact
            Lagrangian Hessian (Gauss-Newton, i.e. left out, when None).
        screen: with ``SQPOptions.screen``, a hard row farther than this from both of
            its bounds at the current iterate is left out of that iteration's QP (None:
            always in); the line search still judges every row.
    """

    fun: Callable
    jac: Callable
    stages: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    soft: float | None = None
    name: str = "constraint"
    hess: Callable | None = None
    screen: float | None = None

    def __post_init__(self):
        object.__setattr__(self, "stages", np.atleast_1d(np.asarray(self.stages, dtype=int)))
        object.__setattr__(self, "lo", np.asarray(self.lo, dtype=float))
        object.__setattr__(self, "hi", np.asarray(self.hi, dtype=float))
        if self.soft is not None and not self.soft > 0:
            raise ValueError(f"{self.name}: soft penalty must be > 0, got {self.soft}")

    @classmethod
    def linear(cls, Cz, Cu, lo, hi, stages, *, soft=None, name="linear", screen=None):
        """``lo <= Cz z_k + Cu u_k <= hi``; ``Cz [nc, nx]`` or ``[M, nc, nx]``, ``Cu`` likewise."""
        Cz = np.asarray(Cz, float)
        Cu = np.asarray(Cu, float)
        M = len(np.atleast_1d(stages))

        def fun(z, u, k):
            return np.einsum("...ij,mj->mi", Cz, z) + np.einsum("...ij,mj->mi", Cu, u) if Cz.ndim == 2 \
                else np.einsum("mij,mj->mi", Cz, z) + np.einsum("mij,mj->mi", Cu, u)

        Gz = np.broadcast_to(Cz, (M,) + Cz.shape[-2:])
        Gu = np.broadcast_to(Cu, (M,) + Cu.shape[-2:])

        def jac(z, u, k):
            return Gz, Gu

        return cls(fun, jac, stages, lo, hi, soft, name, screen=screen)

    @classmethod
    def nonlinear(cls, fun, jac, stages, *, hess=None, soft=None, name="nonlinear", screen=None):
        """``c(z_k, u_k, k) <= 0``."""
        return cls(fun, jac, stages, -np.inf, 0.0, soft, name, hess, screen)


@dataclass(frozen=True)
class OCP:
    """A discrete-time optimal control problem (see the module docstring).

    Attributes:
        dynamics: ``f(z [M, nx], u [M, nu], k [M]) -> [M, nx]``.
        jacobians: ``(z, u, k) -> (A [M, nx, nx], B [M, nx, nu])``.
        cost: :class:`QuadraticCost` (fixes ``N``, ``nx``, ``nu``).
        x0: ``[nx]`` initial state (``z_0 = x0``).
        u_lo, u_hi: control bounds broadcastable to ``[N, nu]``.
        z_lo, z_hi: state bounds broadcastable to ``[N + 1, nx]`` (row 0 is ignored).
        constraints: tuple of :class:`StageConstraint`.
        dynamics_hessian: optional ``(z, u, k, lam [M, nx]) -> (Hzz [M, nx, nx],
            Hzu [M, nx, nu], Huu [M, nu, nu])``, the second derivatives of
            ``lam' f(z, u, k)``; with it the QP uses the exact Lagrangian Hessian
            (convexified by a diagonal shift when indefinite), without it Gauss-Newton.
        step_proximal: weight(s) broadcastable to ``[N, nu]`` of a Levenberg-Marquardt term
            ``1/2 du' diag(w) du`` on the control step: added to the QP's Hessian only (not
            to the cost or its gradient), so it vanishes at a solution and damps the steps.
    """

    dynamics: Callable
    jacobians: Callable
    cost: QuadraticCost
    x0: np.ndarray
    u_lo: np.ndarray = -np.inf
    u_hi: np.ndarray = np.inf
    z_lo: np.ndarray = -np.inf
    z_hi: np.ndarray = np.inf
    constraints: tuple = ()
    dynamics_hessian: Callable | None = None
    step_proximal: np.ndarray = 0.0

    def __post_init__(self):
        N, nu = self.cost.uref.shape
        nx = self.cost.zref.shape[1]
        object.__setattr__(self, "x0", np.asarray(self.x0, float).reshape(nx))
        object.__setattr__(self, "u_lo", np.broadcast_to(np.asarray(self.u_lo, float), (N, nu)))
        object.__setattr__(self, "u_hi", np.broadcast_to(np.asarray(self.u_hi, float), (N, nu)))
        object.__setattr__(self, "z_lo", np.broadcast_to(np.asarray(self.z_lo, float), (N + 1, nx)))
        object.__setattr__(self, "z_hi", np.broadcast_to(np.asarray(self.z_hi, float), (N + 1, nx)))
        object.__setattr__(self, "constraints", tuple(self.constraints))
        object.__setattr__(self, "step_proximal", np.broadcast_to(np.asarray(self.step_proximal, float), (N, nu)))
        for c in self.constraints:
            if c.stages.min() < 0 or c.stages.max() > N:
                raise ValueError(f"{c.name}: stages must lie in 0..{N}")

    @property
    def N(self) -> int:
        return self.cost.uref.shape[0]

    @property
    def nx(self) -> int:
        return self.cost.zref.shape[1]

    @property
    def nu(self) -> int:
        return self.cost.uref.shape[1]

    def replace(self, **changes) -> "OCP":
        return replace(self, **changes)


@dataclass(frozen=True)
class SQPOptions:
    """Options of :class:`SQP`.

    Attributes:
        max_iter: SQP iteration cap (1 with ``line_search=False``: real-time iteration).
        tol_stationarity, tol_feasibility, tol_complementarity: KKT tolerances (inf-norms).
        line_search: filter line search (else full steps).
        final_kkt: evaluate the KKT residuals after the last step (costs one more
            linearization; the RTI MPC turns it off).
        check_kkt: evaluate the KKT residuals at all (off: iterate ``max_iter`` times,
            the real-time iteration's choice; the status is then at best ``MAX_ITER``).
        qp_eps_abs: ProxSuite's absolute tolerance.
        qp_max_iter: ProxSuite's iteration cap.
        soft_quadratic: ``eps`` of the ``eps/2 s^2`` regularization of the slacks.
        soft_mode: ``"elastic"``: solve each QP with the soft rows hard first and add the
            slacks only when that QP is infeasible or a soft multiplier reaches its
            penalty (same answer; ProxSuite needs ~40x fewer iterations without the
            slacks, docs/sqp_mpc.md); once the hard attempt of a QP failed, the next
            ``elastic_retry`` QPs of the same shape skip it (an SQP whose soft rows cannot
            hold for many iterations, like the Chardonnay's first solve, would otherwise pay
            for a failed attempt at every QP: 28 of its 58 QPs); ``"slack"``: always with
            the slacks.
        elastic_retry: QPs that skip the hard attempt after it failed (0: never skip).
        screen: leave out of each QP the hard rows farther from their bounds than their
            constraint's ``screen`` margin (a working-set heuristic for warm-started
            re-solves: smaller QPs; the filter line search still sees every row).
        elastic_max_iter, elastic_max_iter_in: ProxSuite's outer and inner iteration caps
            of the hard-first attempt (its work is bounded by their product).
        hessian_min_eig: smallest eigenvalue kept when an exact Hessian is convexified.
        warm_start_duals: pass multiplier guesses to ProxSuite (off: see controllers/qp.py).
        backend: ``"condensed"`` (ProxSuite dense on the condensed QP), ``"sparse"``
            (ProxSuite sparse on the stacked QP) or ``"auto"``: condensed while
            ``N nu <= condense_max`` (measured in docs/sqp_mpc.md: condensing wins
            for short horizons, and becomes slow and ill-conditioned for long ones).
        second_order_correction: try one second-order correction when the full step is
            rejected (avoids the Maratos effect near the solution).
        watchdog: when a full step is rejected near feasibility, take it tentatively and
            keep it only if the next full step improves on the point before it.
        gamma_theta, gamma_phi, delta, s_theta, s_phi, eta, backtrack, min_step:
            filter line-search constants (Waechter and Biegler 2005, section 2).
    """

    max_iter: int = 50
    tol_stationarity: float = 1e-6
    tol_feasibility: float = 1e-8
    tol_complementarity: float = 1e-8
    line_search: bool = True
    final_kkt: bool = True
    check_kkt: bool = True
    qp_eps_abs: float = 1e-9
    qp_max_iter: int = 1000
    soft_quadratic: float = 1e-6
    soft_mode: str = "elastic"
    elastic_max_iter: int = 30
    elastic_max_iter_in: int = 100
    elastic_retry: int = 8
    screen: bool = False
    hessian_min_eig: float = 1e-8
    warm_start_duals: bool = False
    backend: str = "condensed"
    condense_max: int = 10 ** 9
    second_order_correction: bool = True
    watchdog: bool = True
    gamma_theta: float = 1e-5
    gamma_phi: float = 1e-5
    delta: float = 1.0
    s_theta: float = 1.1
    s_phi: float = 2.3
    eta: float = 1e-4
    backtrack: float = 0.5
    min_step: float = 1e-6

    def __post_init__(self):
        if self.max_iter < 1:
            raise ValueError(f"max_iter must be >= 1, got {self.max_iter}")


@dataclass(frozen=True)
class KKTResiduals:
    """KKT residuals (inf-norms) of an iterate and the tolerances they are judged by."""

    stationarity: float
    feasibility: float
    complementarity: float
    tol_stationarity: float
    tol_feasibility: float
    tol_complementarity: float

    @property
    def converged(self) -> bool:
        return (self.stationarity <= self.tol_stationarity and self.feasibility <= self.tol_feasibility
                and self.complementarity <= self.tol_complementarity)


@dataclass(frozen=True)
class IterationLog:
    """One SQP iteration: the iterate's merit pair and KKT residuals, then the step taken."""

    iteration: int
    cost: float
    infeasibility: float
    stationarity: float
    feasibility: float
    complementarity: float
    step: float
    qp_iterations: int
    qp_status: str
    qp_time: float


@dataclass(frozen=True)
class SQPResult:
    """Result of :meth:`SQP.solve`.

    Attributes:
        status: :class:`SQPStatus`.
        z: ``[N + 1, nx]`` states; u: ``[N, nu]`` controls (the last accepted
            iterate; a solution only when ``ok``, or an RTI step when ``MAX_ITER``).
        duals: ``(mu_rows, mu_box)``: signed multipliers of the constraint rows
            (state bounds, then each StageConstraint stage by stage) and of the
            control bounds ``[N, nu]``.
        cost: ``J`` (with soft penalties) at ``(z, u)``.
        iterations: QPs solved.
        kkt: :class:`KKTResiduals` at ``(z, u)`` (None if not evaluated).
        log: tuple of :class:`IterationLog`.
        solve_time: wall time [s]; qp_time: of which in ProxSuite [s].
        row_keys: ``[m, 3]`` (group, stage, index) of each constraint row (group -1:
            state bounds), used to shift the duals.
    """

    status: SQPStatus
    z: np.ndarray
    u: np.ndarray
    duals: tuple
    cost: float
    iterations: int
    kkt: KKTResiduals | None
    log: tuple
    solve_time: float
    qp_time: float
    row_keys: np.ndarray = field(repr=False, default=None)

    @property
    def ok(self) -> bool:
        """True when converged, or when stopped at ``max_iter`` after successful QPs."""
        return self.status in (SQPStatus.CONVERGED, SQPStatus.MAX_ITER)

    @property
    def converged(self) -> bool:
        return self.status is SQPStatus.CONVERGED

    def shifted(self, dynamics: Callable | None = None, *, duals: bool = True):
        """Warm start for the problem one stage later: ``(z, u, duals)``.

        States and controls move one stage forward; the last control is
        repeated and the last state is ``dynamics(z_N, u_{N-1})`` when given
        (else repeated).  Row multipliers move to the row with the same group and
        index one stage earlier (zero where none); ``duals=False`` skips them (None).
        """
        z = np.empty_like(self.z)
        u = np.empty_like(self.u)
        z[:-1] = self.z[1:]
        u[:-1] = self.u[1:]
        u[-1] = self.u[-1]
        N = len(self.u)
        if dynamics is None:
            z[-1] = self.z[-1]
        else:
            z[-1] = dynamics(self.z[-1:], self.u[-1:], np.array([N - 1]))[0]
        if not duals:
            return z, u, None
        mu_rows, mu_box = self.duals
        mb = np.empty_like(mu_box)
        mb[:-1] = mu_box[1:]
        mb[-1] = mu_box[-1]
        mr = np.zeros_like(mu_rows)
        if self.row_keys is not None and len(mu_rows):
            index = {tuple(key): i for i, key in enumerate(self.row_keys.tolist())}
            for i, (g, k, j) in enumerate(self.row_keys.tolist()):
                src = index.get((g, k + 1, j))
                if src is not None:
                    mr[i] = mu_rows[src]
        return z, u, (mr, mb)


@dataclass
class _Point:
    """Everything evaluated at one iterate."""

    z: np.ndarray
    u: np.ndarray
    fz: np.ndarray            # f(z_k, u_k), [N, nx]
    defects: np.ndarray       # fz - z[1:]
    e0: np.ndarray            # x0 - z0
    rows: np.ndarray          # constraint values, [m]
    cost: float               # J without the soft penalties
    penalty: float
    theta: float


class SQP:
    """SQP solver owning its warm-started ProxSuite QP (see the module docstring)."""

    def __init__(self, options: SQPOptions | None = None, **kw):
        self.options = SQPOptions(**kw) if options is None else replace(options, **kw)
        o = self.options
        self.qp = DenseQP(eps_abs=o.qp_eps_abs, max_iter=o.qp_max_iter, warm_start_duals=o.warm_start_duals)
        self._layout_cache = {}
        self._sparse = None
        # the hard-first attempt of the elastic mode gets few iterations: when the
        # soft rows cannot all hold, ProxSuite's infeasibility detection can take
        # seconds, and the slack QP answers the same question reliably
        self.qp_hard = DenseQP(eps_abs=o.qp_eps_abs, max_iter=o.elastic_max_iter, max_iter_in=o.elastic_max_iter_in)
        self.elastic_fallbacks = 0      # QPs that needed the slacks (diagnostics)
        # QP shapes whose last elastic attempt failed -> QPs of that shape skipped since
        # (the next SQP iterations of the same problem go straight to the slack QP)
        self._needs_slacks = {}

    # ---- constraint rows -------------------------------------------------------------
    def _layout(self, ocp: OCP):
        """Row structure of ``ocp`` (cached on its structure; state-bound values refreshed)."""
        fin = np.isfinite(ocp.z_lo[1:]) | np.isfinite(ocp.z_hi[1:])
        key = (ocp.N, ocp.nx, ocp.nu, tuple(id(c) for c in ocp.constraints), fin.tobytes(),
               (ocp.z_lo[1:] == ocp.z_hi[1:]).tobytes())
        lay = self._layout_cache.get(key)
        if lay is None:
            if len(self._layout_cache) > 64:
                self._layout_cache.clear()
            lay = self._layout_uncached(ocp)
            lay["_hold"] = ocp.constraints          # keeps the ids in the key alive
            self._layout_cache[key] = lay
        else:
            n_sb = lay["n_sb"]
            if n_sb:
                lay = dict(lay)
                lo = lay["lo"].copy()
                hi = lay["hi"].copy()
                lo[:n_sb] = ocp.z_lo[lay["sb_k"], lay["sb_i"]]
                hi[:n_sb] = ocp.z_hi[lay["sb_k"], lay["sb_i"]]
                lay["lo"], lay["hi"] = lo, hi
        return lay

    def _layout_uncached(self, ocp: OCP):
        N, nx, nu = ocp.N, ocp.nx, ocp.nu
        stage_list, lo_list, hi_list, rho_list, keys, screen_list = [], [], [], [], [], []
        zl, zh = ocp.z_lo[1:], ocp.z_hi[1:]
        kk, ii = np.nonzero(np.isfinite(zl) | np.isfinite(zh))
        sb_stage = kk + 1
        stage_list.append(sb_stage)
        lo_list.append(zl[kk, ii])
        hi_list.append(zh[kk, ii])
        rho_list.append(np.zeros(len(kk)))
        screen_list.append(np.full(len(kk), np.inf))
        keys.append(np.stack([np.full(len(kk), -1), sb_stage, ii], axis=1))
        groups = []
        for gi, c in enumerate(ocp.constraints):
            zero_u = np.zeros((len(c.stages), nu))
            zs = np.zeros((len(c.stages), nx))
            nc = np.asarray(c.fun(zs, zero_u, c.stages)).shape[1]
            M = len(c.stages)
            lo = np.broadcast_to(c.lo, (M, nc)).reshape(-1)
            hi = np.broadcast_to(c.hi, (M, nc)).reshape(-1)
            st = np.repeat(c.stages, nc)
            stage_list.append(st)
            lo_list.append(lo)
            hi_list.append(hi)
            rho_list.append(np.full(M * nc, 0.0 if c.soft is None else float(c.soft)))
            screen_list.append(np.full(M * nc, np.inf if c.screen is None else float(c.screen)))
            keys.append(np.stack([np.full(M * nc, gi), st, np.tile(np.arange(nc), M)], axis=1))
            groups.append(nc)
        offsets = np.cumsum([len(kk)] + [len(c.stages) * nc for c, nc in zip(ocp.constraints, groups)])
        stages = np.concatenate(stage_list).astype(int)
        lo = np.concatenate(lo_list)
        hi = np.concatenate(hi_list)
        rho = np.concatenate(rho_list)
        soft = rho > 0
        # soft rows become one-sided QP rows with a slack each (two for two-sided rows)
        su = np.nonzero(soft & np.isfinite(hi))[0]
        sl = np.nonzero(soft & np.isfinite(lo))[0]
        return {
            "sb_k": sb_stage, "sb_i": ii, "n_sb": len(kk), "groups": groups, "offsets": offsets,
            "stages": stages, "lo": lo, "hi": hi, "rho": rho, "soft": soft, "hard": ~soft,
            "soft_up": su, "soft_lo": sl,
            "eq": np.nonzero(~soft & (lo == hi))[0], "ineq": np.nonzero(~soft & (lo != hi))[0], "keys": np.concatenate(keys).astype(int),
            "u_in_row": stages < N, "screen": np.concatenate(screen_list),
        }

    def _rows(self, ocp: OCP, lay, z, u, *, jac: bool):
        """Constraint values ``[m]`` and (if ``jac``) Jacobians ``Gz [m, nx]``, ``Gu [m, nu]``."""
        n_sb = lay["n_sb"]
        vals = [z[lay["sb_k"], lay["sb_i"]]]
        Gz = [np.zeros((n_sb, ocp.nx))] if jac else None
        Gu = [np.zeros((n_sb, ocp.nu))] if jac else None
        if jac and n_sb:
            Gz[0][np.arange(n_sb), lay["sb_i"]] = 1.0
        u_ext = np.vstack([u, np.zeros((1, ocp.nu))])
        for c, nc in zip(ocp.constraints, lay["groups"]):
            zk, uk = z[c.stages], u_ext[c.stages]
            vals.append(np.asarray(c.fun(zk, uk, c.stages)).reshape(-1))
            if jac:
                a, b = c.jac(zk, uk, c.stages)
                Gz.append(np.asarray(a).reshape(-1, ocp.nx))
                Gu.append(np.asarray(b).reshape(-1, ocp.nu))
        v = np.concatenate(vals)
        if not jac:
            return v
        return v, np.concatenate(Gz), np.concatenate(Gu)

    # ---- merit pair ------------------------------------------------------------------
    def _point(self, ocp, lay, z, u) -> _Point:
        k = np.arange(ocp.N)
        fz = np.asarray(ocp.dynamics(z[:-1], u, k))
        defects = fz - z[1:]
        e0 = ocp.x0 - z[0]
        rows = self._rows(ocp, lay, z, u, jac=False)
        viol = np.maximum(rows - lay["hi"], 0.0) + np.maximum(lay["lo"] - rows, 0.0)
        soft = lay["soft"]
        # the QP's slack cost rho s + eps/2 s^2, with s the violation
        penalty = float(np.sum(lay["rho"] * viol) + 0.5 * self.options.soft_quadratic * np.sum(viol[soft] ** 2))
        hard = lay["hard"]
        ubv = np.maximum(u - ocp.u_hi, 0.0) + np.maximum(ocp.u_lo - u, 0.0)
        theta = float(np.sum(np.abs(e0)) + np.sum(np.abs(defects)) + np.sum(viol[hard]) + np.sum(ubv))
        return _Point(z, u, fz, defects, e0, rows, ocp.cost.value(z, u), penalty, theta)

    # ---- solve -----------------------------------------------------------------------
    def solve(self, ocp: OCP, z_init=None, u_init=None, *, duals=None) -> SQPResult:
        """Solve ``ocp`` from the initial guess (see the module docstring).

        Args:
            z_init: ``[N + 1, nx]`` states; default: rollout of ``u_init`` from ``x0``.
            u_init: ``[N, nu]``; default: midpoint of finite control bounds, else 0.
            duals: ``(mu_rows, mu_box)`` from a previous result (e.g. ``shifted()``).
        """
        t0 = time.perf_counter()
        o = self.options
        N, nx, nu = ocp.N, ocp.nx, ocp.nu
        if u_init is None:
            lo, hi = ocp.u_lo, ocp.u_hi
            u_init = np.clip(0.0, lo, hi)
            both = np.isfinite(lo) & np.isfinite(hi)
            u_init[both] = 0.5 * (lo[both] + hi[both])
        u = np.array(u_init, dtype=float).reshape(N, nu)
        if z_init is None:
            z = np.empty((N + 1, nx))
            z[0] = ocp.x0
            for k in range(N):
                z[k + 1] = ocp.dynamics(z[k:k + 1], u[k:k + 1], np.array([k]))[0]
        else:
            z = np.array(z_init, dtype=float).reshape(N + 1, nx)
        lay = self._layout(ocp)
        m = len(lay["stages"])
        if duals is None or len(duals[0]) != m:
            mu_rows = np.zeros(m)
            mu_box = np.zeros((N, nu)) if duals is None else np.asarray(duals[1], float).reshape(N, nu)
        else:
            mu_rows = np.asarray(duals[0], float).copy()
            mu_box = np.asarray(duals[1], float).reshape(N, nu).copy()
        pt = self._point(ocp, lay, z, u)
        filt: list[tuple[float, float]] = []
        theta_max = 1e4 * max(1.0, pt.theta)
        theta_min = 1e-4 * max(1.0, pt.theta)
        log = []
        watch = None            # watchdog reference while a tentative full step is being tried
        watched_out = False
        status = SQPStatus.MAX_ITER
        kkt = None
        qp_time = 0.0
        n_qp = 0
        for it in range(o.max_iter + 1):
            if it == o.max_iter and not o.final_kkt:
                kkt = None
                break
            qpd = self._build_qp(ocp, lay, pt, mu_rows, partial=o.check_kkt)
            if o.check_kkt:
                kkt = self._kkt(ocp, lay, pt, qpd, mu_rows, mu_box)
                entry = dict(iteration=it, cost=pt.cost + pt.penalty, infeasibility=pt.theta,
                             stationarity=kkt.stationarity, feasibility=kkt.feasibility,
                             complementarity=kkt.complementarity)
            else:
                kkt = None
                entry = dict(iteration=it, cost=pt.cost + pt.penalty, infeasibility=pt.theta,
                             stationarity=np.nan, feasibility=np.nan, complementarity=np.nan)
            if kkt is not None and kkt.converged:
                status = SQPStatus.CONVERGED
                log.append(IterationLog(**entry, step=0.0, qp_iterations=0, qp_status="", qp_time=0.0))
                break
            if it == o.max_iter:
                log.append(IterationLog(**entry, step=0.0, qp_iterations=0, qp_status="", qp_time=0.0))
                break
            lq = self._screened(lay, pt) if o.screen and self._backend(ocp) == "condensed" else lay
            qpd = self._finish_condensed(ocp, lq, pt, qpd)
            qr = self._solve_qp(qpd)
            qp_time += qr.solve_time
            n_qp += 1
            if not qr.ok:
                status = SQPStatus.INFEASIBLE if qr.status is QPStatus.PRIMAL_INFEASIBLE else SQPStatus.QP_FAILED
                log.append(IterationLog(**entry, step=0.0, qp_iterations=qr.iterations,
                                        qp_status=qr.status.value, qp_time=qr.solve_time))
                break
            dz, du = self._step(qpd, qr)
            new_rows, new_box = self._qp_duals(qpd.get("lay", lay), qpd, qr)
            alpha = 1.0
            if o.line_search and watch is not None:
                # watchdog phase: the full step must improve on the reference point
                trial = self._point(ocp, lay, pt.z + dz, pt.u + du)
                ref = watch["pt"]
                if self._acceptable_to(trial, ref.theta, ref.cost + ref.penalty, filt):
                    pt_new = trial
                    watch = None
                else:
                    # give up the tentative steps: back to the reference point, backtrack there
                    pt, mu_rows, mu_box = watch["pt"], watch["mu_rows"], watch["mu_box"]
                    dz, du, qpd, qr = watch["dz"], watch["du"], watch["qpd"], watch["qr"]
                    new_rows, new_box = self._qp_duals(qpd.get("lay", lay), qpd, qr)
                    filt[:] = watch["filt"]
                    watch = None
                    alpha, pt_new, qr_used = self._filter_search(ocp, lay, pt, dz, du, qpd, qr, filt,
                                                                 theta_max, theta_min)
                    if qr_used is not qr:
                        new_rows, new_box = self._qp_duals(qpd.get("lay", lay), qpd, qr_used)
                    watched_out = True
            elif o.line_search:
                filt_before = list(filt)
                alpha, pt_new, qr_used = self._filter_search(ocp, lay, pt, dz, du, qpd, qr, filt,
                                                             theta_max, theta_min)
                if qr_used is not qr:
                    new_rows, new_box = self._qp_duals(qpd.get("lay", lay), qpd, qr_used)
                    n_qp += 1
                    qp_time += qr_used.solve_time
                if alpha < 1.0 and o.watchdog and not watched_out and pt.theta <= theta_min:
                    # Maratos effect near a solution: take the full step tentatively (the
                    # watchdog of Chamberlain et al. 1982, as in Waechter and Biegler 2006)
                    trial = self._point(ocp, lay, pt.z + dz, pt.u + du)
                    if np.isfinite(trial.theta) and np.isfinite(trial.cost) and trial.theta <= theta_max:
                        watch = {"pt": pt, "mu_rows": mu_rows, "mu_box": mu_box, "dz": dz, "du": du,
                                 "qpd": qpd, "qr": qr, "filt": filt_before}
                        filt[:] = filt_before
                        new_rows, new_box = self._qp_duals(qpd.get("lay", lay), qpd, qr)
                        alpha, pt_new = 1.0, trial
                watched_out = False
            elif it == o.max_iter - 1 and not o.final_kkt:
                # last real-time step: nothing more is evaluated at the new iterate
                pt_new = _Point(pt.z + dz, pt.u + du, None, None, None, None, np.nan, 0.0, np.nan)
            else:
                pt_new = self._point(ocp, lay, pt.z + dz, pt.u + du)
            log.append(IterationLog(**entry, step=alpha, qp_iterations=qr.iterations,
                                    qp_status=qr.status.value, qp_time=qr.solve_time))
            if pt_new is None:
                status = SQPStatus.LINE_SEARCH_FAILED
                break
            pt = pt_new
            mu_rows = (1 - alpha) * mu_rows + alpha * new_rows
            mu_box = (1 - alpha) * mu_box + alpha * new_box
        return SQPResult(status=status, z=pt.z, u=pt.u, duals=(mu_rows, mu_box),
                         cost=pt.cost + pt.penalty, iterations=n_qp, kkt=kkt, log=tuple(log),
                         solve_time=time.perf_counter() - t0, qp_time=qp_time, row_keys=lay["keys"])

    # ---- QP --------------------------------------------------------------------------
    @staticmethod
    def _screened(lay, pt):
        """``lay`` without the hard inequality rows farther than their screening margin
        from both bounds at ``pt`` (StageConstraint.screen)."""
        hard = lay["ineq"]
        r = pt.rows[hard]
        gap = np.minimum(r - lay["lo"][hard], lay["hi"][hard] - r)
        keep = gap <= lay["screen"][hard]
        if np.all(keep):
            return lay
        return dict(lay, ineq=hard[keep])

    def _build_qp(self, ocp, lay, pt: _Point, mu_rows, *, partial: bool = False):
        """Linearize at ``pt`` and build the QP; ``partial``: only what the KKT test needs
        (condensed backend; :meth:`_finish_condensed` completes it)."""
        N, nx, nu = ocp.N, ocp.nx, ocp.nu
        k = np.arange(N)
        A, B = ocp.jacobians(pt.z[:-1], pt.u, k)
        A = np.asarray(A)
        B = np.asarray(B)
        gz, gu = ocp.cost.gradients(pt.z, pt.u)
        v, Gz, Gu = self._rows(ocp, lay, pt.z, pt.u, jac=True)
        st = lay["stages"]
        Q, R, S = ocp.cost.Q, ocp.cost.R, None
        exact = ocp.dynamics_hessian is not None or any(c.hess is not None for c in ocp.constraints)
        if exact:
            Q = (np.einsum("ki,ij->kij", Q, np.eye(nx)) if Q.ndim == 2 else Q.copy())
            R = (np.einsum("ki,ij->kij", R, np.eye(nu)) if R.ndim == 2 else R.copy())
            S = np.zeros((N, nx, nu))
        if np.any(ocp.step_proximal):
            R = R + (ocp.step_proximal if R.ndim == 2 else np.einsum("ki,ij->kij", ocp.step_proximal, np.eye(nu)))
        if ocp.dynamics_hessian is not None:
            # exact Lagrangian Hessian: add lam_{k+1}' d2f_k, with the costates of
            # the current multipliers (lam_N = gz_N + Gz'mu, lam_k = gz_k + Gz'mu + A_k'lam_{k+1})
            agg = gz.copy()
            np.add.at(agg, st, Gz * mu_rows[:, None])
            lam = np.empty((N + 1, nx))
            lam[N] = agg[N]
            for j in range(N - 1, -1, -1):
                lam[j] = agg[j] + A[j].T @ lam[j + 1]
            Hzz, Hzu, Huu = ocp.dynamics_hessian(pt.z[:-1], pt.u, k, lam[1:])
            Q[:N] += Hzz
            R += Huu
            S += Hzu
        u_ext = None
        for c, nc, off in zip(ocp.constraints, lay["groups"], lay["offsets"][:-1]):
            if c.hess is None:
                continue
            if u_ext is None:
                u_ext = np.vstack([pt.u, np.zeros((1, nu))])
            M = len(c.stages)
            hzz, hzu, huu = c.hess(pt.z[c.stages], u_ext[c.stages], c.stages,
                                   mu_rows[off:off + M * nc].reshape(M, nc))
            np.add.at(Q, c.stages, hzz)
            inside = c.stages < N
            np.add.at(S, c.stages[inside], np.asarray(hzu)[inside])
            np.add.at(R, c.stages[inside], np.asarray(huu)[inside])
        if self._backend(ocp) == "sparse":
            return self._build_sparse(ocp, lay, pt, A, B, Q, R, S, exact, gz, gu, v, Gz, Gu)
        Gam, w = condense(A, B, pt.defects, pt.e0)
        part = {"backend": "condensed", "partial": True, "Gam": Gam, "w": w, "gz": gz, "gu": gu, "Gz": Gz,
                "Gu": Gu, "Ak": A, "Bk": B, "Q": Q, "R": R, "S": S, "exact": exact, "v": v}
        return part if partial else self._finish_condensed(ocp, lay, pt, part)

    def _finish_condensed(self, ocp, lay, pt, part):
        """The condensed QP's matrices and vectors from a linearization (``partial`` dict)."""
        if not part.get("partial"):
            return part
        N, nu = ocp.N, ocp.nu
        Gam, w, gz, gu, Gz, Gu = part["Gam"], part["w"], part["gz"], part["gu"], part["Gz"], part["Gu"]
        A, B, Q, R, S, exact, v = part["Ak"], part["Bk"], part["Q"], part["R"], part["S"], part["exact"], part["v"]
        st = lay["stages"]
        H, g = condensed_cost(Gam, w, Q, gz, R, gu, S, A=A, B=B)
        if exact:
            H = _convexify(H, self.options.hessian_min_eig)
        eq, hard = lay["eq"], lay["ineq"]
        su, sl = lay["soft_up"], lay["soft_lo"]
        ns = len(su) + len(sl)
        nd = N * nu
        n = nd + ns
        nh = len(hard)
        # condensed rows [., N nu] of the rows in this QP only (screened rows are left out)
        used = np.concatenate([hard, su, sl, eq]).astype(int)
        Crow = stage_rows(Gam, st[used], Gz[used], Gu[used])
        C = np.zeros((nh + ns, n))
        # hard rows, then soft upper rows: C du - s <= hi - lin0; soft lower rows: C du + s >= lo - lin0
        C[:, :nd] = Crow[:nh + ns]
        C[nh + np.arange(ns), nd + np.arange(ns)] = np.concatenate([-np.ones(len(su)), np.ones(len(sl))])
        Aeq = None
        if len(eq):
            Aeq = np.zeros((len(eq), n))
            Aeq[:, :nd] = Crow[nh + ns:]
        rho_s = np.concatenate([lay["rho"][su], lay["rho"][sl]])
        if ns:
            Hf = np.zeros((n, n))
            Hf[:nd, :nd] = H
            Hf[nd + np.arange(ns), nd + np.arange(ns)] = self.options.soft_quadratic
        else:
            Hf = H
        lb = np.concatenate([(ocp.u_lo - pt.u).reshape(-1), np.zeros(ns)])
        ub = np.concatenate([(ocp.u_hi - pt.u).reshape(-1), np.full(ns, np.inf)])
        hi_r, lo_r = lay["hi"], lay["lo"]
        # current slack values of the soft rows, for the line search's model decrease
        s_cur = np.concatenate([np.maximum(pt.rows[su] - hi_r[su], 0.0),
                                np.maximum(lo_r[sl] - pt.rows[sl], 0.0)])
        qpd = {"backend": "condensed", "H": Hf, "C": C, "lb": lb, "ub": ub, "A": Aeq, "Gam": Gam, "w": w,
               "lay": lay,
               "gz": gz, "gu": gu, "ns": ns, "rho_s": rho_s, "s_cur": s_cur, "Ak": A, "Bk": B,
               "Q": Q, "S": S, "Gz": Gz, "Gu": Gu}
        lin0 = v + np.einsum("mi,mi->m", Gz, w[st])               # row value at du = 0
        qpd.update(self._qp_vectors(lay, qpd, g, lin0))
        return qpd

    def _backend(self, ocp) -> str:
        b = self.options.backend
        if b == "auto":
            return "condensed" if ocp.N * ocp.nu <= self.options.condense_max else "sparse"
        return b

    def _build_sparse(self, ocp, lay, pt, A, B, Q, R, S, exact, gz, gu, v, Gz, Gu):
        """The stacked multiple-shooting QP for ProxSuite's sparse backend."""
        from .qp import csc, stacked_matrices

        N, nx, nu = ocp.N, ocp.nx, ocp.nu
        Qf = np.einsum("ki,ij->kij", Q, np.eye(nx)) if Q.ndim == 2 else Q
        Rf = np.einsum("ki,ij->kij", R, np.eye(nu)) if R.ndim == 2 else R
        if exact:
            Qf, Rf, S = _convexify_stages(Qf, Rf, S, self.options.hessian_min_eig)
        st = lay["stages"]
        eq, hard = lay["eq"], lay["ineq"]
        su, sl = lay["soft_up"], lay["soft_lo"]
        order = np.concatenate([hard, su, sl, eq]).astype(int)
        sign = np.concatenate([np.zeros(len(hard)), -np.ones(len(su)), np.ones(len(sl)), np.zeros(len(eq))])
        H, dyn, crow, n = stacked_matrices(A, B, Qf, Rf, S, st[order], Gz[order], Gu[order], sign,
                                           self.options.soft_quadratic)
        ns = len(su) + len(sl)
        nh = len(hard)
        nin = nh + ns
        ny = (N + 1) * nx + N * nu
        r, c, val = crow
        is_eq = r >= nin
        ne_dyn = (N + 1) * nx
        Aeq = csc(np.concatenate([dyn[0], r[is_eq] - nin + ne_dyn]), np.concatenate([dyn[1], c[is_eq]]),
                  np.concatenate([dyn[2], val[is_eq]]), (ne_dyn + len(eq), n))
        from .qp import stacked_indices

        iz, iu = stacked_indices(N, nx, nu)
        nb = N * nu
        rb = nin + np.arange(nb + ns)
        cb = np.concatenate([iu.reshape(-1), ny + np.arange(ns)])
        Cin = csc(np.concatenate([r[~is_eq], rb]), np.concatenate([c[~is_eq], cb]),
                  np.concatenate([val[~is_eq], np.ones(nb + ns)]), (nin + nb + ns, n))
        rho_s = np.concatenate([lay["rho"][su], lay["rho"][sl]])
        g = np.zeros(n)
        g[iz.reshape(-1)] = gz.reshape(-1)
        g[iu.reshape(-1)] = gu.reshape(-1)
        g[ny:] = rho_s
        hi_r, lo_r = lay["hi"], lay["lo"]
        s_cur = np.concatenate([np.maximum(pt.rows[su] - hi_r[su], 0.0),
                                np.maximum(lo_r[sl] - pt.rows[sl], 0.0)])
        qpd = {"backend": "sparse", "H": H, "A": Aeq, "C": Cin, "g": g, "iz": iz, "iu": iu, "ny": ny,
               "gz": gz, "gu": gu, "ns": ns, "nin": nin, "rho_s": rho_s, "s_cur": s_cur, "Ak": A, "Bk": B,
               "Gz": Gz, "Gu": Gu, "u_lo": ocp.u_lo - pt.u, "u_hi": ocp.u_hi - pt.u}
        qpd.update(self._sparse_vectors(lay, qpd, pt.defects, pt.e0, v))
        return qpd

    def _sparse_vectors(self, lay, qpd, c, e0, v):
        eq, hard = lay["eq"], lay["ineq"]
        su, sl = lay["soft_up"], lay["soft_lo"]
        lo_r, hi_r = lay["lo"], lay["hi"]
        nh = len(hard)
        ns = qpd["ns"]
        nb = qpd["u_lo"].size
        l = np.full(qpd["nin"] + nb + ns, -np.inf)
        uu = np.full(qpd["nin"] + nb + ns, np.inf)
        l[:nh] = lo_r[hard] - v[hard]
        uu[:nh] = hi_r[hard] - v[hard]
        uu[nh:nh + len(su)] = hi_r[su] - v[su]
        l[nh + len(su):nh + ns] = lo_r[sl] - v[sl]
        l[nh + ns:nh + ns + nb] = qpd["u_lo"].reshape(-1)
        uu[nh + ns:nh + ns + nb] = qpd["u_hi"].reshape(-1)
        l[nh + ns + nb:] = 0.0
        b = np.concatenate([e0, c.reshape(-1), lo_r[eq] - v[eq]])
        return {"l": l, "u": uu, "b": b}

    def _solve_qp(self, qpd, vec=None):
        vec = qpd if vec is None else vec
        if qpd["backend"] == "sparse":
            if self._sparse is None:
                from .qp import SparseQP

                o = self.options
                self._sparse = SparseQP(eps_abs=o.qp_eps_abs, max_iter=o.qp_max_iter)
            return self._sparse.solve(qpd["H"], qpd["g"], qpd["A"], vec["b"], qpd["C"], vec["l"], vec["u"])
        ns = qpd["ns"]
        # the QP's family: variables and slacks (screening changes the row count between QPs)
        shape = (len(qpd["lb"]), ns)
        skips = self._needs_slacks.get(shape, 0)
        if skips:
            self._needs_slacks[shape] = (skips + 1) % (self.options.elastic_retry + 1)
        if ns and self.options.soft_mode == "elastic" and not skips:
            # the soft rows as hard rows first: when that QP is feasible and every soft
            # row's multiplier is below its penalty, its answer (with s = 0) solves the
            # exact-penalty QP too; otherwise solve the QP with the slacks
            nd = len(qpd["lb"]) - ns
            A = qpd["A"]
            qr = self.qp_hard.solve(qpd["H"][:nd, :nd], vec["g"][:nd], qpd["C"][:, :nd], vec["l"], vec["u"],
                                    qpd["lb"][:nd], qpd["ub"][:nd], A=None if A is None else A[:, :nd], b=vec["b"])
            nh = qpd["C"].shape[0] - ns
            if qr.ok and np.all(np.abs(qr.z[nh:]) < qpd["rho_s"]):
                return QPResult(status=qr.status, x=np.concatenate([qr.x, np.zeros(ns)]), y=qr.y, z=qr.z,
                                z_box=np.concatenate([qr.z_box, qpd["rho_s"] - np.abs(qr.z[nh:])]),
                                iterations=qr.iterations, solve_time=qr.solve_time,
                                primal_residual=qr.primal_residual, dual_residual=qr.dual_residual)
            self.elastic_fallbacks += 1
            if self.options.elastic_retry:
                self._needs_slacks[shape] = 1
        return self.qp.solve(qpd["H"], vec["g"], qpd["C"], vec["l"], vec["u"], qpd["lb"], qpd["ub"],
                             A=qpd["A"], b=vec["b"])

    def _step(self, qpd, qr, w=None):
        """``(dz [N + 1, nx], du [N, nu])`` of a QP answer."""
        if qpd["backend"] == "sparse":
            return qr.x[qpd["iz"]], qr.x[qpd["iu"]]
        N, nu = qpd["gu"].shape
        nd = N * nu
        w = qpd["w"] if w is None else w
        dz = (qpd["Gam"].reshape(-1, nd) @ qr.x[:nd]).reshape(w.shape) + w
        return dz, qr.x[:nd].reshape(N, nu)

    def _slacks(self, qpd, qr):
        if qpd["backend"] == "sparse":
            return qr.x[qpd["ny"]:]
        N, nu = qpd["gu"].shape
        return qr.x[N * nu:]

    def _qp_vectors(self, lay, qpd, g, lin0):
        """Gradient and bound vectors of the QP for the row values ``lin0`` at ``du = 0``."""
        eq, hard = lay["eq"], lay["ineq"]
        su, sl = lay["soft_up"], lay["soft_lo"]
        lo_r, hi_r = lay["lo"], lay["hi"]
        nh = len(hard)
        m_qp = nh + len(su) + len(sl)
        l = np.full(m_qp, -np.inf)
        uu = np.full(m_qp, np.inf)
        l[:nh] = lo_r[hard] - lin0[hard]
        uu[:nh] = hi_r[hard] - lin0[hard]
        uu[nh:nh + len(su)] = hi_r[su] - lin0[su]
        l[nh + len(su):] = lo_r[sl] - lin0[sl]
        return {"g": np.concatenate([g, qpd["rho_s"]]), "l": l, "u": uu,
                "b": lo_r[eq] - lin0[eq] if len(eq) else None}

    def _acceptable_to(self, trial, theta, phi, filt) -> bool:
        """Filter acceptance and sufficient decrease of ``trial`` against ``(theta, phi)``."""
        o = self.options
        th_t, ph_t = trial.theta, trial.cost + trial.penalty
        if not (np.isfinite(th_t) and np.isfinite(ph_t)):
            return False
        if not all(th_t <= (1 - o.gamma_theta) * tj or ph_t <= pj - o.gamma_phi * tj for tj, pj in filt):
            return False
        return th_t <= (1 - o.gamma_theta) * theta or ph_t <= phi - o.gamma_phi * theta

    def _second_order_correction(self, ocp, lay, pt, trial, dz, du, qpd):
        """QP step with the constraints' second-order error at the trial point removed.

        Linearized constraints ``c(x) + J d = 0`` become ``J d_soc + c(x + d) - J d = 0``
        (Waechter and Biegler 2005, section 2.4); for the dynamics that is the
        defect ``c_k = f(z_k + dz_k, u_k + du_k) - z_{k+1} - A_k dz_k - B_k du_k``.
        """
        A, B = qpd["Ak"], qpd["Bk"]
        c_soc = trial.fz - pt.z[1:] - np.einsum("kij,kj->ki", A, dz[:-1]) - np.einsum("kij,kj->ki", B, du)
        st = lay["stages"]
        nxr = np.einsum("mi,mi->m", qpd["Gz"], dz[st]) + np.einsum(
            "mi,mi->m", qpd["Gu"], np.vstack([du, np.zeros((1, du.shape[1]))])[st])
        v_soc = trial.rows - nxr
        if qpd["backend"] == "sparse":
            vec = self._sparse_vectors(lay, qpd, c_soc, pt.e0, v_soc)
            w = None
        else:
            w = free_response(A, c_soc, pt.e0)
            lin0 = v_soc + np.einsum("mi,mi->m", qpd["Gz"], w[st])
            g = condensed_gradient(qpd["Gam"], w, qpd["Q"], qpd["gz"], qpd["gu"], qpd["S"])
            vec = self._qp_vectors(qpd.get("lay", lay), qpd, g, lin0)
        qr = self._solve_qp(qpd, vec)
        if not qr.ok:
            return None
        dz2, du2 = self._step(qpd, qr, w)
        return dz2, du2, qr

    def _qp_duals(self, lay, qpd, qr):
        """Per-row signed multipliers (soft copies merged) and control-bound multipliers."""
        m = len(lay["stages"])
        mu = np.zeros(m)
        eq, hard = lay["eq"], lay["ineq"]
        nh = len(hard)
        if qpd["backend"] == "sparse":
            mu[eq] = qr.y[qpd["iz"].size:]
        else:
            mu[eq] = qr.y
        mu[hard] = qr.z[:nh]
        su, sl = lay["soft_up"], lay["soft_lo"]
        mu[su] += qr.z[nh:nh + len(su)]
        mu[sl] += qr.z[nh + len(su):nh + len(su) + len(sl)]
        N, nu = qpd["gu"].shape
        if qpd["backend"] == "sparse":
            nin = qpd["nin"]
            return mu, qr.z[nin:nin + N * nu].reshape(N, nu)
        return mu, qr.z_box[:N * nu].reshape(N, nu)

    # ---- KKT -------------------------------------------------------------------------
    def _kkt(self, ocp, lay, pt: _Point, qpd, mu_rows, mu_box) -> KKTResiduals:
        o = self.options
        N, nu = ocp.N, ocp.nu
        # costates solve the state stationarity exactly; what is left is the
        # control stationarity (the reduced gradient of the Lagrangian)
        st = lay["stages"]
        agg = qpd["gz"].copy()
        np.add.at(agg, st, qpd["Gz"] * mu_rows[:, None])
        gu = qpd["gu"] + mu_box
        inside = st < N
        np.add.at(gu, st[inside], qpd["Gu"][inside] * mu_rows[inside, None])
        if qpd["backend"] == "condensed":
            # Gam' agg is the costate recursion's B_k' lam_{k+1} (one product)
            gu += (qpd["Gam"].reshape(-1, N * nu).T @ agg.reshape(-1)).reshape(N, nu)
        else:
            A, B = qpd["Ak"], qpd["Bk"]
            lam = agg[N]
            for j in range(N - 1, -1, -1):
                gu[j] += B[j].T @ lam
                lam = agg[j] + A[j].T @ lam
        stat = float(np.max(np.abs(gu))) if gu.size else 0.0
        rows, lo, hi = pt.rows, lay["lo"], lay["hi"]
        hard = lay["hard"]
        viol = np.maximum(rows - hi, 0.0) + np.maximum(lo - rows, 0.0)
        ubv = np.maximum(pt.u - ocp.u_hi, 0.0) + np.maximum(ocp.u_lo - pt.u, 0.0)
        feas = max(float(np.max(np.abs(pt.e0))), float(np.max(np.abs(pt.defects))) if N else 0.0,
                   float(np.max(viol[hard])) if hard.any() else 0.0, float(np.max(ubv)) if ubv.size else 0.0)
        # complementarity: |mu| times the distance to the bound it pushes against; a
        # multiplier on an infinite bound (a dual-feasibility error) counts as |mu|
        up = np.maximum(mu_rows, 0.0)
        dn = np.maximum(-mu_rows, 0.0)
        soft = lay["soft"]
        du_hi = _dist(hi, rows)
        du_lo = _dist(rows, lo)
        # a soft row may sit beyond its bound: its slack absorbs the violation
        du_hi[soft] = np.where(np.isfinite(hi[soft]), np.maximum(hi[soft] - rows[soft], 0.0), 1.0)
        du_lo[soft] = np.where(np.isfinite(lo[soft]), np.maximum(rows[soft] - lo[soft], 0.0), 1.0)
        gap_u = up * du_hi
        gap_l = dn * du_lo
        soft_c = (np.abs(lay["rho"][soft] + self.options.soft_quadratic * viol[soft] - np.abs(mu_rows[soft]))
                  * viol[soft]) if soft.any() else np.zeros(0)
        bu = np.maximum(mu_box, 0.0) * _dist(ocp.u_hi, pt.u)
        bl = np.maximum(-mu_box, 0.0) * _dist(pt.u, ocp.u_lo)
        comp = 0.0
        for arr in (gap_u, gap_l, soft_c, bu, bl):
            if arr.size:
                comp = max(comp, float(np.max(arr)))
        return KKTResiduals(stat, feas, comp, o.tol_stationarity, o.tol_feasibility, o.tol_complementarity)

    # ---- filter line search ------------------------------------------------------------
    def _filter_search(self, ocp, lay, pt, dz, du, qpd, qr, filt, theta_max, theta_min):
        """Backtracking filter line search; returns ``(alpha, new point or None, QP used)``."""
        o = self.options
        phi = pt.cost + pt.penalty
        theta = pt.theta
        N, nu = du.shape
        # directional derivative of phi along the step (soft part: the QP's slack model)
        s_qp = self._slacks(qpd, qr)
        dphi = float(np.sum(qpd["gz"] * dz) + np.sum(qpd["gu"] * du)
                     + np.sum(qpd["rho_s"] * (s_qp - qpd["s_cur"])))
        switching_base = dphi < 0

        def acceptable(alpha, trial):
            th_t, ph_t = trial.theta, trial.cost + trial.penalty
            if not (np.isfinite(th_t) and np.isfinite(ph_t)) or th_t > theta_max:
                return False
            if not all(th_t <= (1 - o.gamma_theta) * tj or ph_t <= pj - o.gamma_phi * tj for tj, pj in filt):
                return False
            switching = switching_base and alpha * (-dphi) ** o.s_phi > o.delta * theta ** o.s_theta
            if theta <= theta_min and switching:
                return ph_t <= phi + o.eta * alpha * dphi                      # f-type step
            if th_t <= (1 - o.gamma_theta) * theta or ph_t <= phi - o.gamma_phi * theta:
                filt.append(((1 - o.gamma_theta) * theta, phi - o.gamma_phi * theta))
                return True                                                   # h-type step
            return theta == 0.0 and th_t == 0.0 and ph_t <= phi + 1e-12 * max(1.0, abs(phi))

        alpha = 1.0
        first = True
        while alpha >= o.min_step:
            trial = self._point(ocp, lay, pt.z + alpha * dz, pt.u + alpha * du)
            if acceptable(alpha, trial):
                return alpha, trial, qr
            if first and o.second_order_correction:
                first = False
                soc = self._second_order_correction(ocp, lay, pt, trial, dz, du, qpd)
                if soc is not None:
                    dz2, du2, qr2 = soc
                    trial2 = self._point(ocp, lay, pt.z + dz2, pt.u + du2)
                    if acceptable(1.0, trial2):
                        return 1.0, trial2, qr2
            alpha *= o.backtrack
        return alpha, None, qr


def _dist(a, b):
    """``|a - b|`` where both are finite, 1 where either is infinite."""
    with np.errstate(invalid="ignore"):
        return np.where(np.isfinite(a) & np.isfinite(b), np.abs(a - b), 1.0)


def _convexify_stages(Q, R, S, min_eig):
    """Per-stage eigenvalue floor of ``[[Q_k, S_k], [S_k', R_k]]`` (sparse backend)."""
    N1, nx, _ = Q.shape
    N, nu, _ = R.shape
    M = np.zeros((N1, nx + nu, nx + nu))
    M[:, :nx, :nx] = Q
    M[:N, nx:, nx:] = R
    if S is not None:
        M[:N, :nx, nx:] = S
        M[:N, nx:, :nx] = np.swapaxes(S, 1, 2)
    M[N:, nx:, nx:] = np.eye(nu)
    lam, V = np.linalg.eigh(M)
    if lam.min() >= min_eig:
        return Q, R, S
    lam = np.maximum(lam, min_eig)
    M = np.einsum("kij,kj,klj->kil", V, lam, V)
    return M[:, :nx, :nx], M[:N, nx:, nx:], M[:N, :nx, nx:]


def _convexify(H, min_eig):
    """``H + delta I`` with its smallest eigenvalue at least ``min_eig`` (``delta = 0`` when
    ``H`` is already positive definite): an inertia correction that shifts the whole
    spectrum, computed from the smallest eigenvalue (Lanczos for large ``H``)."""
    n = len(H)
    if n > 1000:
        # Lanczos for the smallest eigenvalue: O(n^2) per product instead of a factorization
        from scipy.sparse.linalg import ArpackNoConvergence, eigsh

        try:
            lam_min = float(eigsh(H, k=1, which="SA", tol=1e-8, return_eigenvectors=False)[0])
            if lam_min >= min_eig:
                return H
            delta = 1.01 * (min_eig - lam_min) + 1e-10 * float(np.max(np.abs(np.diag(H))))
            return H + delta * np.eye(n)
        except ArpackNoConvergence:
            pass
    try:
        np.linalg.cholesky(H)
        return H
    except np.linalg.LinAlgError:
        pass
    lam_min = float(np.linalg.eigvalsh(H)[0])
    delta = 1.01 * (min_eig - lam_min) + 1e-12 * float(np.max(np.abs(np.diag(H))))
    Hs = H + delta * np.eye(n)
    for _ in range(30):
        try:
            np.linalg.cholesky(Hs)
            return Hs
        except np.linalg.LinAlgError:
            delta *= 2.0
            Hs = H + delta * np.eye(n)
    raise np.linalg.LinAlgError("could not convexify the QP Hessian")


def fd_dynamics_hessian(jacobians: Callable, eps: float = 1e-5) -> Callable:
    """A ``dynamics_hessian`` for :class:`OCP` by central differences of the Jacobians.

    ``d2 (lam' f) / d(z, u)^2`` column ``j`` is ``(J(x + eps e_j) - J(x - eps e_j))' lam / (2 eps)``
    with ``J = [A, B]``; batched over stages, ``2 (nx + nu)`` Jacobian calls, symmetrized.
    Error ``O(eps^2)`` (checked against the analytic Hessian in tests/test_sqp.py).
    """

    def hess(z, u, k, lam):
        M, nx = z.shape
        nu = u.shape[1]
        n = nx + nu
        H = np.empty((M, n, n))
        for j in range(n):
            zp, zm, up, um = z, z, u, u
            if j < nx:
                zp = z.copy()
                zm = z.copy()
                zp[:, j] += eps
                zm[:, j] -= eps
            else:
                up = u.copy()
                um = u.copy()
                up[:, j - nx] += eps
                um[:, j - nx] -= eps
            Ap, Bp = jacobians(zp, up, k)
            Am, Bm = jacobians(zm, um, k)
            H[:, :nx, j] = np.einsum("kij,ki->kj", np.asarray(Ap) - np.asarray(Am), lam) / (2 * eps)
            H[:, nx:, j] = np.einsum("kij,ki->kj", np.asarray(Bp) - np.asarray(Bm), lam) / (2 * eps)
        H = 0.5 * (H + np.swapaxes(H, 1, 2))
        return H[:, :nx, :nx], H[:, :nx, nx:], H[:, nx:, nx:]

    return hess


def rotating_vector_ocp(N: int, alpha: float = 1.0, beta: float = 1.0, *, exact: bool = True) -> OCP:
    """Seed 003, Exercise 2: ``x_{k+1} = R(u_k) x_k`` from (1, 0) to (0, 1).

    Cost ``sum_{k=0}^{N} alpha |x_k|^2 + sum_{k<N} beta u_k^2``; the optimum is
    ``u_k = pi / (2N)`` (``u_N = 0`` is not a variable here).  The reachable set
    is the unit circle, so the terminal condition is written ``x_N[0] = 0,
    x_N[1] >= 1/2`` (the same point): the two equalities ``x_N = (0, 1)`` are
    linearly dependent in every linearization (LICQ fails everywhere) and their
    linearization is inconsistent off the circle.  ``exact`` adds the dynamics'
    second derivatives (the exact Lagrangian Hessian).
    """

    def f(z, u, k):
        c, s = np.cos(u[:, 0]), np.sin(u[:, 0])
        return np.stack([c * z[:, 0] - s * z[:, 1], s * z[:, 0] + c * z[:, 1]], axis=1)

    def rot_prime(u):
        c, s = np.cos(u[:, 0]), np.sin(u[:, 0])
        Rp = np.empty((len(u), 2, 2))
        Rp[:, 0, 0], Rp[:, 0, 1], Rp[:, 1, 0], Rp[:, 1, 1] = -s, -c, c, -s
        return Rp

    def jac(z, u, k):
        c, s = np.cos(u[:, 0]), np.sin(u[:, 0])
        A = np.empty((len(u), 2, 2))
        A[:, 0, 0], A[:, 0, 1], A[:, 1, 0], A[:, 1, 1] = c, -s, s, c
        return A, np.einsum("kij,kj->ki", rot_prime(u), z)[:, :, None]

    def hess(z, u, k, lam):
        # f = R(u) z: d2f/dz2 = 0, d2f/dz du = R'(u), d2f/du2 = R''(u) z = -R(u) z
        Hzu = np.einsum("ki,kij->kj", lam, rot_prime(u))[:, :, None]
        Huu = -np.einsum("ki,ki->k", lam, f(z, u, k))[:, None, None]
        return np.zeros((len(u), 2, 2)), Hzu, Huu

    cost = QuadraticCost(Q=np.full((N + 1, 2), 2 * alpha), zref=np.zeros((N + 1, 2)),
                         R=np.full((N, 1), 2 * beta), uref=np.zeros((N, 1)))
    zl = np.full((N + 1, 2), -np.inf)
    zh = np.full((N + 1, 2), np.inf)
    zl[N] = [0.0, 0.5]
    zh[N] = [0.0, np.inf]
    return OCP(f, jac, cost, x0=[1.0, 0.0], z_lo=zl, z_hi=zh, dynamics_hessian=hess if exact else None)


def solve(ocp: OCP, z_init=None, u_init=None, *, duals=None, options: SQPOptions | None = None,
          **kw) -> SQPResult:
    """One-shot :meth:`SQP.solve` with a fresh solver (keyword options as in :class:`SQPOptions`)."""
    return SQP(options, **kw).solve(ocp, z_init, u_init, duals=duals)
