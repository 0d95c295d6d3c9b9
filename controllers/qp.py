r"""The one QP builder of the project: condensed optimal-control QPs solved by ProxSuite.

SQP (``controllers/sqp.py``), the looping MPC (``controllers/mpc.py``) and the
Flying-Chardonnay NLMPC all solve, at each iterate, the same linear-quadratic
subproblem in deviation coordinates ``dz_k``, ``du_k`` (``k = 0..N``)::

    min  sum_k 1/2 dz_k' Q_k dz_k + gz_k' dz_k + sum_k 1/2 du_k' R_k du_k + gu_k' du_k + rho' s + eps/2 |s|^2
    s.t. dz_{k+1} = A_k dz_k + B_k du_k + c_k,      dz_0 = e_0   (fixed: the initial-state error)
         lb_k <= du_k <= ub_k,                        s >= 0
         lo_i <= Gz_i dz_{k_i} + Gu_i du_{k_i} (+- s_i) <= hi_i    (one row i per constraint)

**Condensing.**  The dynamics are eliminated: ``dz_k = Gam_k du + w_k`` with
``Gam_k [nx, N nu]`` the sensitivity of the state to the stacked controls and
``w_k`` the free response to ``e_0`` and the defects ``c``::

    Gam_0 = 0, w_0 = e_0;   Gam_{k+1} = A_k Gam_k + B_k E_k,   w_{k+1} = A_k w_k + c_k,

so the QP has ``n = N nu + n_soft`` variables only, a dense Hessian
``H = sum_k Gam_k' Q_k Gam_k + blkdiag(R)``, gradient
``g = sum_k Gam_k' (Q_k w_k + gz_k) + gu``, box bounds on ``du`` (ProxSuite's
native box constraints) and one dense inequality row per state / stage
constraint.  Why condensed dense: measured on the looping MPC (N = 50,
``scripts/bench_mpc.py --qp-forms``): ProxSuite dense on the condensed form
solves in a fraction of the time of ProxSuite sparse on the stacked form
``y = [z_0, u_0, z_1, ...]`` (see ``docs/sqp_mpc.md``), in agreement with
NOTES-mujoco-rerun.md; the condensing itself is a handful of batched numpy
products.

**Multipliers.**  ProxSuite returns signed multipliers: ``z_i > 0`` when the
upper side of row ``i`` is active, ``z_i < 0`` for the lower side, and the
QP's stationarity is ``H x + g + C' z + z_box = 0``.

The ProxSuite object is kept and reused with ``update`` when the dimensions
do not change (a shrinking horizon gets a fresh one per size).  Warm starts
pass the primal guess only; passing the previous multipliers after
``update`` was seen to diverge (NOTES-mujoco-rerun.md; ``tests/test_qp.py``
checks what we rely on).
"""

from __future__ import annotations

import enum
import time
from dataclasses import dataclass

import numpy as np

__all__ = ["QPStatus", "QPResult", "DenseQP", "condense", "free_response", "condensed_cost",
           "condensed_gradient", "stage_rows"]

BIG = 1e20  # ProxSuite's stand-in for an infinite bound


class QPStatus(enum.Enum):
    SOLVED = "solved"
    MAX_ITER = "max_iter"
    PRIMAL_INFEASIBLE = "primal_infeasible"
    DUAL_INFEASIBLE = "dual_infeasible"
    FAILED = "failed"  # NaN in the answer, or any other ProxSuite outcome


@dataclass(frozen=True)
class QPResult:
    """Answer of one QP.

    Attributes:
        status: :class:`QPStatus`; only ``SOLVED`` answers may be used as a step.
        x: ``[n]`` primal solution.
        y: ``[n_eq]`` equality multipliers.
        z: ``[n_in]`` signed inequality multipliers (upper side positive).
        z_box: ``[n]`` signed multipliers of the box constraints.
        iterations: ProxSuite iterations.
        solve_time: wall time of update + solve [s].
        primal_residual, dual_residual: ProxSuite's residuals at the answer.
    """

    status: QPStatus
    x: np.ndarray
    y: np.ndarray
    z: np.ndarray
    z_box: np.ndarray
    iterations: int
    solve_time: float
    primal_residual: float
    dual_residual: float

    @property
    def ok(self) -> bool:
        return self.status is QPStatus.SOLVED


def _status(qp_status, x) -> QPStatus:
    from proxsuite import proxqp

    out = proxqp.QPSolverOutput
    if not np.all(np.isfinite(x)):
        return QPStatus.FAILED
    if qp_status == out.PROXQP_SOLVED:
        return QPStatus.SOLVED
    if qp_status == out.PROXQP_MAX_ITER_REACHED:
        return QPStatus.MAX_ITER
    if qp_status in (out.PROXQP_PRIMAL_INFEASIBLE, out.PROXQP_SOLVED_CLOSEST_PRIMAL_FEASIBLE):
        return QPStatus.PRIMAL_INFEASIBLE
    if qp_status == out.PROXQP_DUAL_INFEASIBLE:
        return QPStatus.DUAL_INFEASIBLE
    return QPStatus.FAILED


def _guess(name: str):
    from proxsuite import proxqp

    return getattr(proxqp.InitialGuess, name)


class DenseQP:
    """A ProxSuite dense QP ``min 1/2 x'Hx + g'x, l <= Cx <= u, lb <= x <= ub`` (``Ax = b`` optional).

    Owns the ProxSuite object (a resource worth keeping: its workspace and
    preconditioner) and re-initialises it only when a dimension changes.

    Args:
        eps_abs: ProxSuite's absolute tolerance on the primal and dual residuals.
        max_iter: ProxSuite's cap on its *outer* (proximal / multiplier-update) iterations.
        max_iter_in: its cap on the inner iterations of each outer one (None: ProxSuite's
            1500).  The reported ``iterations`` count inner ones, so the work of one solve is
            bounded by ``max_iter * max_iter_in``, not by ``max_iter``: measured on a
            Chardonnay QP, ``max_iter = 5`` still ran 323 iterations.
        warm_start_duals: also pass the caller's multiplier guess (off by default, see module doc).
    """

    def __init__(self, *, eps_abs: float = 1e-9, eps_rel: float = 0.0, max_iter: int = 1000,
                 warm_start_duals: bool = False, max_iter_in: int | None = None):
        self.eps_abs = eps_abs
        self.eps_rel = eps_rel
        self.max_iter = max_iter
        self.max_iter_in = max_iter_in
        self.warm_start_duals = warm_start_duals
        self._qp = None
        self._dims = None

    def _make(self, n: int, n_eq: int, n_in: int, box: bool):
        from proxsuite import proxqp

        qp = proxqp.dense.QP(n, n_eq, n_in, box)
        qp.settings.eps_abs = self.eps_abs
        qp.settings.eps_rel = self.eps_rel
        qp.settings.max_iter = self.max_iter
        qp.settings.verbose = False
        return qp

    def solve(self, H, g, C, l, u, lb, ub, *, A=None, b=None, x0=None, y0=None, z0=None) -> QPResult:
        """Solve; ``x0`` (and, if enabled, ``y0``, ``z0``) warm-start ProxSuite.

        Infinite bounds are allowed (replaced by ``+-1e20``).
        """
        t0 = time.perf_counter()
        n = len(g)
        n_eq = 0 if A is None else A.shape[0]
        n_in = C.shape[0]
        l = np.maximum(l, -BIG)
        u = np.minimum(u, BIG)
        lb = np.maximum(lb, -BIG)
        ub = np.minimum(ub, BIG)
        if n_in == 0:
            C = np.zeros((0, n))
        box = bool(np.any(lb > -BIG) or np.any(ub < BIG))
        dims = (n, n_eq, n_in, box)
        if self._qp is None or dims != self._dims:
            self._qp = self._make(*dims)
            self._dims = dims
            if box:
                self._qp.init(H, g, A, b, C, l, u, lb, ub)
            else:
                self._qp.init(H, g, A, b, C, l, u)
        elif box:
            self._qp.update(H=H, g=g, A=A, b=b, C=C, l=l, u=u, l_box=lb, u_box=ub)
        else:
            self._qp.update(H=H, g=g, A=A, b=b, C=C, l=l, u=u)
        qp = self._qp
        # tolerances and caps may change between calls (the object outlives them)
        qp.settings.eps_abs = self.eps_abs
        qp.settings.max_iter = self.max_iter
        if self.max_iter_in is not None:
            qp.settings.max_iter_in = self.max_iter_in
        # An explicit all-zero dual guess made ProxSuite stall or diverge on
        # small well-posed QPs (tests/test_qp.py); without a guess it starts
        # from its own equality-constrained point.
        if x0 is None and (z0 is None or not self.warm_start_duals):
            qp.settings.initial_guess = _guess("NO_INITIAL_GUESS")
            qp.solve()
        else:
            qp.settings.initial_guess = _guess("WARM_START")
            xg = np.zeros(n) if x0 is None else np.asarray(x0, float)
            if self.warm_start_duals and z0 is not None:
                qp.solve(xg, None if y0 is None else np.asarray(y0, float), np.asarray(z0, float)[:n_in])
            else:
                qp.solve(xg, None, None)
        res = qp.results
        x = np.array(res.x)
        zz = np.array(res.z)
        info = res.info
        return QPResult(
            status=_status(info.status, x), x=x, y=np.array(res.y), z=zz[:n_in],
            z_box=zz[n_in:] if box else np.zeros(n),
            iterations=int(info.iter), solve_time=time.perf_counter() - t0,
            primal_residual=float(info.pri_res), dual_residual=float(info.dua_res),
        )


def condense(A: np.ndarray, B: np.ndarray, c: np.ndarray, e0: np.ndarray):
    """Eliminate the linear dynamics: ``dz_k = Gam_k du + w_k``.

    Args:
        A: ``[N, nx, nx]``; B: ``[N, nx, nu]``; c: ``[N, nx]`` defects; e0: ``[nx]``.

    Returns:
        ``Gam [N + 1, nx, N nu]`` (``Gam_k`` is zero in the columns of ``u_j, j >= k``)
        and ``w [N + 1, nx]``.
    """
    N, nx, nu = B.shape
    n = N * nu
    # one extra column carries w, so each stage is a single product
    G = np.empty((N + 1, nx, n + 1))
    if _kernels is not None:
        _kernels[0](np.ascontiguousarray(A, dtype=float), np.ascontiguousarray(B, dtype=float),
                    np.ascontiguousarray(c, dtype=float), np.ascontiguousarray(e0, dtype=float), G)
        return G[:, :, :n], G[:, :, n]
    G[0] = 0.0
    G[0, :, n] = e0
    for k in range(N):
        np.matmul(A[k], G[k], out=G[k + 1])
        G[k + 1, :, k * nu:(k + 1) * nu] = B[k]
        G[k + 1, :, n] += c[k]
    return G[:, :, :n], G[:, :, n]


def free_response(A: np.ndarray, c: np.ndarray, e0: np.ndarray) -> np.ndarray:
    """``w_0 = e0, w_{k+1} = A_k w_k + c_k``: ``[N + 1, nx]``."""
    w = np.empty((len(c) + 1, len(e0)))
    w[0] = e0
    for k in range(len(c)):
        w[k + 1] = A[k] @ w[k] + c[k]
    return w


def condensed_cost(Gam, w, Q, gz, R, gu, S=None, A=None, B=None):
    """Hessian and gradient of the condensed cost in ``du``.

    The stage cost in deviations is ``1/2 [dz; du]' [[Q, S], [S', R]] [dz; du] + gz'dz + gu'du``.
    With ``A``, ``B`` given the Hessian is built in ``O(N^2)`` by the backward
    recursion ``M_N = Q_N, M_k = Q_k + A_k' M_{k+1} A_k`` and, for ``j <= i``,
    ``H_ij = B_i' M_{i+1} Gam_{i+1}[:, j] (+ S_i' Gam_i[:, j] for j < i)`` (the
    "O(N^2) condensing" of Frison and Jorgensen 2013); without them by the plain
    product ``sum_k Gam_k' Q_k Gam_k``, ``O(N^3)``, kept as the reference.

    Args:
        Gam: ``[N + 1, nx, N nu]``; w: ``[N + 1, nx]``.
        Q: ``[N + 1, nx, nx]`` state Hessians, or ``[N + 1, nx]`` diagonals.
        gz: ``[N + 1, nx]`` state gradients at the linearization point.
        R: ``[N, nu, nu]`` control Hessians, or ``[N, nu]`` diagonals.
        gu: ``[N, nu]`` control gradients.
        S: ``[N, nx, nu]`` cross Hessians or None.
        A, B: ``[N, nx, nx]``, ``[N, nx, nu]`` (enable the O(N^2) Hessian).

    Returns:
        ``H [N nu, N nu]`` and ``g [N nu]``.
    """
    Np1, nx, n = Gam.shape
    N, nu = gu.shape
    g = condensed_gradient(Gam, w, Q, gz, gu, S)
    if A is None:
        QG = Q[:, :, None] * Gam if Q.ndim == 2 else np.matmul(Q, Gam)
        Gflat = Gam.reshape(Np1 * nx, n)
        H = Gflat.T @ QG.reshape(Np1 * nx, n)
        if S is not None:
            # dz_k' S_k du_k with dz_k = Gam_k du + w_k: columns of block k get Gam_k' S_k
            M = np.einsum("kin,kij->nkj", Gam[:N], S).reshape(n, N * nu)
            H += M + M.T
    else:
        M = np.empty((N + 1, nx, nx))
        AT = np.swapaxes(A, 1, 2)
        if Q.ndim == 2 and _kernels is not None:
            _kernels[1](np.ascontiguousarray(A, dtype=float), np.ascontiguousarray(Q, dtype=float), M)
        elif Q.ndim == 2:
            dg = np.arange(nx)
            M[N] = np.diag(Q[N])
            for i in range(N - 1, 0, -1):
                np.matmul(AT[i] @ M[i + 1], A[i], out=M[i])
                M[i, dg, dg] += Q[i]
        else:
            M[N] = Q[N]
            for i in range(N - 1, 0, -1):
                M[i] = Q[i] + AT[i] @ M[i + 1] @ A[i]
        # block row i of the lower triangle: B_i' M_{i+1} Gam_{i+1} (columns j <= i)
        BM = np.matmul(np.swapaxes(B, 1, 2), M[1:])                  # [N, nu, nx]
        rows = np.matmul(BM, Gam[1:])                                 # [N, nu, n]
        if S is not None:
            rows[1:] += np.matmul(np.swapaxes(S[1:], 1, 2), Gam[1:N])
        H = rows.reshape(n, n)
        H = np.tril(H, -1)
        di = np.arange(N)
        blocks = np.matmul(BM, B)                                     # diagonal blocks
        H = H + H.T
        for r in range(nu):
            for c in range(nu):
                H[di * nu + r, di * nu + c] = blocks[:, r, c]
    if R.ndim == 2:
        H[np.diag_indices(n)] += R.reshape(-1)
    else:
        for k in range(N):
            H[k * nu:(k + 1) * nu, k * nu:(k + 1) * nu] += R[k]
    return H, g


def condensed_gradient(Gam, w, Q, gz, gu, S=None):
    """The gradient part of :func:`condensed_cost` alone (for a new free response ``w``)."""
    Np1, nx, n = Gam.shape
    Qw = Q * w if Q.ndim == 2 else np.einsum("kij,kj->ki", Q, w)
    g = Gam.reshape(Np1 * nx, n).T @ (Qw + gz).reshape(-1) + gu.reshape(-1)
    if S is not None:
        g += np.einsum("kij,ki->kj", S, w[:len(gu)]).reshape(-1)
    return g


def stage_rows(Gam, stages, Gz, Gu=None):
    """Rows of the condensed constraint matrix for stage constraints.

    Row ``i`` constrains ``Gz_i dz_{k_i} + Gu_i du_{k_i}``; in ``du`` it is
    ``Gz_i Gam_{k_i} + Gu_i E_{k_i}``.

    Args:
        Gam: ``[N + 1, nx, N nu]``.
        stages: ``[m]`` int stage of each row.
        Gz: ``[m, nx]``; Gu: ``[m, nu]`` or None (stage-N rows must have zero ``Gu``).

    Returns:
        ``[m, N nu]``.
    """
    stages = np.asarray(stages, dtype=int)
    nz = Gz != 0
    if np.all(np.count_nonzero(nz, axis=1) == 1):
        # rows on single state components (bounds, altitude): a gather, not a product
        comp = np.argmax(nz, axis=1)
        C = Gam[stages, comp] * Gz[np.arange(len(stages)), comp][:, None]
    else:
        C = np.einsum("mi,min->mn", Gz, Gam[stages])
    if Gu is not None:
        nu = Gu.shape[1]
        N = Gam.shape[2] // nu
        inside = stages < N
        rows = np.nonzero(inside)[0]
        cols = stages[inside][:, None] * nu + np.arange(nu)
        C[rows[:, None], cols] += Gu[inside]
    return C


class SparseQP:
    """A ProxSuite sparse QP ``min 1/2 x'Hx + g'x, Ax = b, l <= Cx <= u`` (scipy CSC matrices).

    Same conventions and statuses as :class:`DenseQP`; the object is rebuilt
    when a dimension or the sparsity pattern's size changes.
    """

    def __init__(self, *, eps_abs: float = 1e-9, eps_rel: float = 0.0, max_iter: int = 1000):
        self.eps_abs = eps_abs
        self.eps_rel = eps_rel
        self.max_iter = max_iter
        self._qp = None
        self._key = None

    def solve(self, H, g, A, b, C, l, u) -> QPResult:
        from proxsuite import proxqp

        t0 = time.perf_counter()
        n = len(g)
        l = np.maximum(l, -BIG)
        u = np.minimum(u, BIG)
        key = (n, A.shape[0], C.shape[0], H.nnz, A.nnz, C.nnz)
        if self._qp is None or key != self._key:
            qp = proxqp.sparse.QP(n, A.shape[0], C.shape[0])
            qp.settings.eps_abs = self.eps_abs
            qp.settings.eps_rel = self.eps_rel
            qp.settings.max_iter = self.max_iter
            qp.settings.verbose = False
            qp.settings.initial_guess = _guess("NO_INITIAL_GUESS")
            qp.init(H, g, A, b, C, l, u)
            self._qp, self._key = qp, key
        else:
            self._qp.update(H, g, A, b, C, l, u)
        qp = self._qp
        qp.solve()
        res = qp.results
        x = np.array(res.x)
        info = res.info
        return QPResult(
            status=_status(info.status, x), x=x, y=np.array(res.y), z=np.array(res.z), z_box=np.zeros(0),
            iterations=int(info.iter), solve_time=time.perf_counter() - t0,
            primal_residual=float(info.pri_res), dual_residual=float(info.dua_res),
        )


def stacked_indices(N: int, nx: int, nu: int):
    """Positions of ``dz_k`` ``[N + 1, nx]`` and ``du_k`` ``[N, nu]`` in ``y = [dz_0, du_0, dz_1, ...]``."""
    w = nx + nu
    iz = np.arange(N + 1)[:, None] * w + np.arange(nx)
    iu = np.arange(N)[:, None] * w + nx + np.arange(nu)
    return iz, iu


def stacked_matrices(A, B, Q, R, S, stages, Gz, Gu, soft_sign, soft_eps):
    """Sparse matrices of the stacked (multiple-shooting) QP, the alternative to condensing.

    Variables ``y = [dz_0, du_0, ..., dz_N, s]``; see the module docstring for
    the problem.  Rows of ``Aeq``: ``dz_0`` (nx), the dynamics
    ``dz_{k+1} - A_k dz_k - B_k du_k`` (N nx), then the equality constraint rows
    selected by the caller; rows of ``Cin``: the inequality rows (with their
    slack columns, ``soft_sign`` +-1 or 0), then ``du`` and ``s`` identities.

    Args:
        A: ``[N, nx, nx]``; B: ``[N, nx, nu]``; Q: ``[N + 1, nx, nx]``; R: ``[N, nu, nu]``;
        S: ``[N, nx, nu]`` or None.
        stages, Gz, Gu: the constraint rows (``[m]``, ``[m, nx]``, ``[m, nu]``).
        soft_sign: ``[m]`` slack coefficient of each row (0 for a hard row); the
            slacks are numbered in row order.

    Returns ``(H, rows_z, rows_u, n)``: the Hessian (CSC), and per-row column
    index / value arrays used by :func:`stacked_rows`.
    """
    import scipy.sparse as sp

    N, nx, nu = B.shape
    iz, iu = stacked_indices(N, nx, nu)
    ns = int(np.count_nonzero(soft_sign))
    n = (N + 1) * nx + N * nu + ns
    # Hessian blocks
    r_ = [np.repeat(iz[:, :, None], nx, 2).reshape(-1), np.repeat(iu[:, :, None], nu, 2).reshape(-1)]
    c_ = [np.repeat(iz[:, None, :], nx, 1).reshape(-1), np.repeat(iu[:, None, :], nu, 1).reshape(-1)]
    v_ = [np.asarray(Q).reshape(-1), np.asarray(R).reshape(-1)]
    if S is not None:
        rz = np.repeat(iz[:N, :, None], nu, 2).reshape(-1)
        cu = np.repeat(iu[:, None, :], nx, 1).reshape(-1)
        r_ += [rz, cu]
        c_ += [cu, rz]
        v_ += [np.asarray(S).reshape(-1), np.asarray(S).reshape(-1)]
    if ns:
        js = (N + 1) * nx + N * nu + np.arange(ns)
        r_.append(js)
        c_.append(js)
        v_.append(np.full(ns, soft_eps))
    H = sp.csc_matrix((np.concatenate(v_), (np.concatenate(r_), np.concatenate(c_))), shape=(n, n))
    # dynamics equality rows
    rows = [np.arange(nx), ]
    cols = [iz[0]]
    vals = [np.ones(nx)]
    k = np.arange(N)
    base = nx + k[:, None] * nx + np.arange(nx)              # [N, nx] row numbers
    rows.append(base.reshape(-1))
    cols.append(iz[1:].reshape(-1))
    vals.append(np.ones(N * nx))
    rows.append(np.repeat(base[:, :, None], nx, 2).reshape(-1))
    cols.append(np.repeat(iz[:N, None, :], nx, 1).reshape(-1))
    vals.append(-np.asarray(A).reshape(-1))
    rows.append(np.repeat(base[:, :, None], nu, 2).reshape(-1))
    cols.append(np.repeat(iu[:, None, :], nx, 1).reshape(-1))
    vals.append(-np.asarray(B).reshape(-1))
    dyn = (np.concatenate(rows), np.concatenate(cols), np.concatenate(vals))
    # constraint rows in y
    stages = np.asarray(stages, int)
    m = len(stages)
    rz = np.repeat(np.arange(m), nx)
    cz = iz[stages].reshape(-1)
    inside = stages < N
    mu_rows = np.nonzero(inside)[0]
    ru = np.repeat(mu_rows, nu)
    cu = iu[stages[inside]].reshape(-1)
    slack_col = np.full(m, -1)
    soft = np.nonzero(soft_sign)[0]
    slack_col[soft] = (N + 1) * nx + N * nu + np.arange(ns)
    crow = (np.concatenate([rz, ru, soft]), np.concatenate([cz, cu, slack_col[soft]]),
            np.concatenate([np.asarray(Gz).reshape(-1), np.asarray(Gu)[inside].reshape(-1),
                            np.asarray(soft_sign, float)[soft]]))
    return H, dyn, crow, n


def csc(rows, cols, vals, shape):
    import scipy.sparse as sp

    return sp.csc_matrix((vals, (rows, cols)), shape=shape)


# --- Optional compiled kernels -------------------------------------------------------
# The two sequential recursions of the condensing (Gam_{k+1} = A_k Gam_k + B_k E_k and
# M_k = Q_k + A_k' M_{k+1} A_k) are N small products each: with numba (the ``fast``
# extra) they run as compiled loops, skipping the zero columns of Gam_k, instead of
# 2 N numpy calls (about 0.3 ms of a 1.7 ms MPC step at N = 50).  Same arithmetic;
# QUADSIM_NO_NUMBA=1 forces the numpy path and tests/test_qp.py compares both.
import os as _os

_kernels = None
try:
    if _os.environ.get("QUADSIM_NO_NUMBA"):
        raise ImportError("disabled by QUADSIM_NO_NUMBA")
    import numba as _nb
except ImportError:  # pragma: no cover - depends on the environment
    _nb = None

if _nb is not None:
    @_nb.njit(cache=True)
    def _condense_compiled(A, B, c, e0, G):
        N, nx, nu = B.shape
        n = N * nu
        G[0, :, :] = 0.0
        for i in range(nx):
            G[0, i, n] = e0[i]
        for k in range(N):
            used = k * nu  # columns of u_j, j >= k, are still zero in Gam_k
            for i in range(nx):
                for j in range(used):
                    acc = 0.0
                    for l in range(nx):
                        acc += A[k, i, l] * G[k, l, j]
                    G[k + 1, i, j] = acc
                for j in range(used, n):
                    G[k + 1, i, j] = 0.0
                acc = c[k, i]
                for l in range(nx):
                    acc += A[k, i, l] * G[k, l, n]
                G[k + 1, i, n] = acc
                for r in range(nu):
                    G[k + 1, i, used + r] = B[k, i, r]

    @_nb.njit(cache=True)
    def _value_recursion_compiled(A, Qd, M):
        N = A.shape[0]
        nx = A.shape[1]
        T = np.empty((nx, nx))
        M[N, :, :] = 0.0
        for i in range(nx):
            M[N, i, i] = Qd[N, i]
        for k in range(N - 1, 0, -1):
            for i in range(nx):  # T = A_k' M_{k+1}
                for j in range(nx):
                    acc = 0.0
                    for l in range(nx):
                        acc += A[k, l, i] * M[k + 1, l, j]
                    T[i, j] = acc
            for i in range(nx):  # M_k = T A_k + diag(Q_k)
                for j in range(nx):
                    acc = 0.0
                    for l in range(nx):
                        acc += T[i, l] * A[k, l, j]
                    M[k, i, j] = acc
                M[k, i, i] += Qd[k, i]

    _kernels = (_condense_compiled, _value_recursion_compiled)
