r"""The one backward Riccati pass shared by TVLQR and iLQR.

Problem (deviation coordinates ``dz``, ``du``; stage index ``n = 0..N-1``)::

    min  sum_n  1/2 dz_n' Q_n dz_n + q_n' dz_n + 1/2 du_n' R_n du_n + r_n' du_n + du_n' S_n dz_n
         + 1/2 dz_N' Q_N dz_N + q_N' dz_N
    s.t. dz_{n+1} = A_n dz_n + B_n du_n + c_n,       lo_n <= du_n <= hi_n (optional)

Without bounds this is solved exactly by the backward recursion with the affine
terms of seed 001 (``P_N = Q_N``, ``p_N = q_N``)::

    Q_zz = Q + A'PA,  Q_uu = R + B'PB,  Q_uz = S + B'PA,
    Q_z  = q + A'(p + P c),  Q_u = r + B'(p + P c),
    K = -Q_uu^{-1} Q_uz,  k = -Q_uu^{-1} Q_u,
    P <- Q_zz + K'Q_uu K + K'Q_uz + Q_uz'K,  p <- Q_z + K'Q_uu k + K'Q_u + Q_uz'k,

and the optimal policy is ``du_n = K_n dz_n + k_n``.  With bounds, ``k_n`` is
the solution of the box QP ``min 1/2 k'Q_uu k + Q_u'k, lo <= k <= hi`` and the
rows of ``K_n`` of the clamped controls are zero (control-limited DDP, Tassa,
Mansard and Todorov 2014).  ``reg`` adds ``reg * I`` to ``Q_uu``
(Levenberg-Marquardt regularization used by iLQR).

Implementation.  With ``K`` zero on the clamped rows and, on the free rows
``f``, ``K_f = -Q_uu,ff^{-1} Q_uz,f`` and ``(Q_uu k + Q_u)_f = 0`` (the box QP's
optimality), the two updates above reduce exactly to::

    P <- Q_zz - M'M,   M = L^{-1} Q_uz,f   (L L' = Q_uu,ff, so P stays symmetric),
    p <- Q_z + Q_uz'k.

For ``nu = 2`` (both drones) the loop works in augmented coordinates
``[dz, 1, du]``: one product ``W_n + [A c B; 0 1 0]' [P p; p' *] [A c B; 0 1 0]``
gives every ``Q_*`` term, and where the box is inactive one Schur complement
updates ``P`` and ``p`` together; the 2x2 Cholesky factor and the box QP are
scalar closed forms, and the unclamped gains are solved for all stages at once
after the loop.  Per-stage numpy calls, not flops, are the cost at this size:
with numba installed (the optional ``fast`` extra) the recursion instead runs
as one compiled loop doing the reference's arithmetic (about 15x faster;
``compiled=False`` or ``QUADSIM_NO_NUMBA=1`` selects the numpy path).
``tests/test_riccati.py`` checks it against the plain recursion above
(:func:`backward_pass_reference`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["BackwardPassResult", "backward_pass", "backward_pass_reference", "box_qp",
           "NotPositiveDefinite"]


class NotPositiveDefinite(np.linalg.LinAlgError):
    """``Q_uu`` (plus regularization) is not positive definite at stage ``n``."""

    def __init__(self, n: int):
        super().__init__(f"Q_uu is not positive definite at stage {n}")
        self.stage = n


@dataclass(frozen=True)
class BackwardPassResult:
    """Gains and value function of the backward pass.

    Attributes:
        K: feedback gains ``[N, nu, nx]``.
        k: feedforward terms ``[N, nu]``.
        P: value Hessians ``[N + 1, nx, nx]``.
        p: value gradients ``[N + 1, nx]``.
        expected_decrease: ``(sum k'Q_u, sum 1/2 k'Q_uu k)``; the model predicts
            a cost change of ``alpha d1 + alpha^2 d2`` for a step ``alpha k``.
        clamped: ``[N, nu]`` bool, controls held at a bound by the box QP.
    """

    K: np.ndarray
    k: np.ndarray
    P: np.ndarray
    p: np.ndarray
    expected_decrease: tuple[float, float]
    clamped: np.ndarray


def box_qp(H: np.ndarray, g: np.ndarray, lo: np.ndarray, hi: np.ndarray,
           x0: np.ndarray | None = None, *, max_iter: int = 50, tol: float = 1e-12):
    """Solve ``min 1/2 x'Hx + g'x`` s.t. ``lo <= x <= hi`` for a small positive definite H.

    A primal active-set method: fix the variables at a bound whose gradient
    pushes outwards, solve the free ones exactly, repeat.  Returns
    ``(x, clamped)``; ``clamped[i]`` is True when ``x[i]`` sits on a bound
    with the gradient pointing out of the box.
    """
    n = len(g)
    x = np.clip(np.zeros(n) if x0 is None else np.asarray(x0, float), lo, hi)
    clamped = np.zeros(n, dtype=bool)
    for _ in range(max_iter):
        grad = H @ x + g
        new_clamped = ((x <= lo + tol) & (grad > 0)) | ((x >= hi - tol) & (grad < 0))
        free = ~new_clamped
        x_new = x.copy()
        if free.any():
            Hff = H[np.ix_(free, free)]
            rhs = -(g[free] + H[np.ix_(free, new_clamped)] @ x[new_clamped])
            x_new[free] = np.linalg.solve(Hff, rhs)
        x_new = np.clip(x_new, lo, hi)
        if np.array_equal(new_clamped, clamped) and np.allclose(x_new, x, atol=tol, rtol=0):
            x = x_new
            break
        x, clamped = x_new, new_clamped
    grad = H @ x + g
    clamped = ((x <= lo + tol) & (grad > 0)) | ((x >= hi - tol) & (grad < 0))
    return x, clamped


def _box_qp2(h11, h12, h22, g1, g2, lo1, lo2, hi1, hi2):
    """Exact 2-variable box QP in scalars: ``(x1, x2, clamped1, clamped2)``.

    The minimiser of a strictly convex quadratic on a rectangle is the
    unconstrained one if it is inside, otherwise the best of the four edge
    minimisers (each a clipped 1-D minimum), corners included.
    """
    det = h11 * h22 - h12 * h12
    x1 = (h12 * g2 - h22 * g1) / det
    x2 = (h12 * g1 - h11 * g2) / det
    if lo1 <= x1 <= hi1 and lo2 <= x2 <= hi2:
        return x1, x2, False, False
    best = None
    for b1 in (lo1, hi1):  # x1 on a bound, x2 free on the edge
        y2 = min(max(-(g2 + h12 * b1) / h22, lo2), hi2)
        f = 0.5 * h11 * b1 * b1 + h12 * b1 * y2 + 0.5 * h22 * y2 * y2 + g1 * b1 + g2 * y2
        if best is None or f < best[0]:
            best = (f, b1, y2)
    for b2 in (lo2, hi2):
        y1 = min(max(-(g1 + h12 * b2) / h11, lo1), hi1)
        f = 0.5 * h11 * y1 * y1 + h12 * y1 * b2 + 0.5 * h22 * b2 * b2 + g1 * y1 + g2 * b2
        if f < best[0]:
            best = (f, y1, b2)
    _, x1, x2 = best
    gr1 = h11 * x1 + h12 * x2 + g1
    gr2 = h12 * x1 + h22 * x2 + g2
    tol = 1e-12
    c1 = (x1 <= lo1 + tol and gr1 > 0.0) or (x1 >= hi1 - tol and gr1 < 0.0)
    c2 = (x2 <= lo2 + tol and gr2 > 0.0) or (x2 >= hi2 - tol and gr2 < 0.0)
    return x1, x2, c1, c2


def _as_stack(X, N, shape):
    X = np.asarray(X, float)
    return np.broadcast_to(X, (N,) + shape) if X.shape == shape else X


def backward_pass(A, B, Q, q, R, r, QN, qN, *, S=None, c=None, reg: float = 0.0,
                  du_lo=None, du_hi=None, compiled: bool = True) -> BackwardPassResult:
    """Backward Riccati recursion with affine terms and optional control bounds.

    Args:
        A: ``[N, nx, nx]``; B: ``[N, nx, nu]``.
        Q: ``[N, nx, nx]``; q: ``[N, nx]``; R: ``[N, nu, nu]``; r: ``[N, nu]``.
        QN: ``[nx, nx]``; qN: ``[nx]``.
        S: ``[N, nu, nx]`` cross terms (default zero).
        c: ``[N, nx]`` dynamics offsets (default zero).
        reg: added to the diagonal of ``Q_uu``.
        du_lo, du_hi: ``[N, nu]`` bounds on ``du`` (both or neither).
        compiled: use the numba kernel when numba is installed (``nu = 2``);
            False forces the numpy implementation.

    Raises:
        NotPositiveDefinite: when ``Q_uu + reg I`` is not positive definite.
    """
    A = np.asarray(A, float)
    B = np.asarray(B, float)
    N, nx, nu = B.shape
    if nu != 2:
        return backward_pass_reference(A, B, Q, q, R, r, QN, qN, S=S, c=c, reg=reg,
                                       du_lo=du_lo, du_hi=du_hi)
    bounded = du_lo is not None
    if bounded != (du_hi is not None):
        raise ValueError("give both du_lo and du_hi, or neither")
    kernel = _compiled_kernel() if compiled else None
    if kernel is not None:
        return _backward_pass_compiled(kernel, A, B, Q, q, R, r, QN, qN, S, c, reg, du_lo, du_hi)
    # Augmented coordinates xi = [dz, 1, du] (na = nx + 1 + nu): the affine terms ride
    # along as the "1" state, so one product H = W + ABa' Pa ABa per stage gives
    # Q_zz, Q_z, Q_uz, Q_u and Q_uu together, and one Schur complement updates P and p.
    ia, iu = nx, nx + 1  # index of the affine state, first control
    na = nx + 1 + nu
    ABa = np.zeros((N, nx + 1, na))
    ABa[:, :nx, :nx] = A
    if c is not None:
        ABa[:, :nx, ia] = c
    ABa[:, :nx, iu:] = B
    ABa[:, ia, ia] = 1.0
    ABat = ABa.transpose(0, 2, 1).copy()
    Wa = np.zeros((N, na, na))
    Wa[:, :nx, :nx] = Q
    qs = _as_stack(q, N, (nx,))
    rs = _as_stack(r, N, (nu,))
    Wa[:, :nx, ia] = qs
    Wa[:, ia, :nx] = qs
    Wa[:, iu:, ia] = rs
    Wa[:, ia, iu:] = rs
    Wa[:, iu:, iu:] = R
    if reg:
        Wa[:, iu, iu] += reg
        Wa[:, iu + 1, iu + 1] += reg
    if S is not None:
        S = np.asarray(S, float)
        Wa[:, iu:, :nx] = S
        Wa[:, :nx, iu:] = S.transpose(0, 2, 1)
    if bounded:
        lo = np.asarray(du_lo, float).tolist()
        hi = np.asarray(du_hi, float).tolist()
    K = np.zeros((N, nu, nx))
    k = np.zeros((N, nu))
    Hs = [None] * N
    Pas = [None] * (N + 1)
    clamped = np.zeros((N, nu), dtype=bool)
    done = np.zeros(N, dtype=bool)  # gains already written by the clamped branch
    Pa = np.zeros((nx + 1, nx + 1))
    Pa[:nx, :nx] = QN
    Pa[:nx, ia] = qN
    Pa[ia, :nx] = qN
    Pas[N] = Pa
    sqrt = math.sqrt
    Linv = np.zeros((2, 2))
    boxed = []  # (n, clamped1, clamped2, k1, k2) of the stages where the box QP was active
    for n in range(N - 1, -1, -1):
        H = Wa[n] + ABat[n] @ (Pa @ ABa[n])
        Hs[n] = H
        (g1, h11, h12), (g2, _, h22) = H[iu:, ia:].tolist()
        # Cholesky of the 2x2 Q_uu in scalars (also the positive-definiteness test).
        if not h11 > 0.0:
            raise NotPositiveDefinite(n)
        l11 = sqrt(h11)
        l21 = h12 / l11
        s22 = h22 - l21 * l21
        if not s22 > 0.0:
            raise NotPositiveDefinite(n)
        inside = True
        if bounded:
            det = h11 * h22 - h12 * h12
            k1 = (h12 * g2 - h22 * g1) / det
            k2 = (h12 * g1 - h11 * g2) / det
            lo1, lo2 = lo[n]
            hi1, hi2 = hi[n]
            inside = lo1 <= k1 <= hi1 and lo2 <= k2 <= hi2
        if inside:
            l22 = sqrt(s22)
            # L^{-1} written in place: building a small array costs more than the product.
            Linv[0, 0] = 1.0 / l11
            Linv[1, 0] = -l21 / (l11 * l22)
            Linv[1, 1] = 1.0 / l22
            M = Linv @ H[iu:, :iu]
            Pa = H[:iu, :iu] - M.T @ M
        else:
            k1, k2, c1, c2 = _box_qp2(h11, h12, h22, g1, g2, lo1, lo2, hi1, hi2)
            boxed.append((n, c1, c2, k1, k2))
            Quz = H[iu:, :nx]
            Pa = H[:iu, :iu].copy()
            if not c1 and not c2:
                l22 = sqrt(s22)
                M = np.array(((1.0 / l11, 0.0), (-l21 / (l11 * l22), 1.0 / l22))) @ Quz
                K[n] = np.array(((-1.0 / l11, l21 / (l11 * l22)), (0.0, -1.0 / l22))) @ M
                Pa[:nx, :nx] -= M.T @ M
            elif not (c1 and c2):
                i, hii = (1, h22) if c1 else (0, h11)
                m = Quz[i] / sqrt(hii)
                K[n, i] = m / -sqrt(hii)
                Pa[:nx, :nx] -= m[:, None] * m
            pz = H[:nx, ia] + k1 * Quz[0] + k2 * Quz[1]
            Pa[:nx, ia] = pz
            Pa[ia, :nx] = pz
        Pas[n] = Pa
    if boxed:
        rows = np.array(boxed)
        idx = rows[:, 0].astype(int)
        done[idx] = True
        clamped[idx] = rows[:, 1:3].astype(bool)
        k[idx] = rows[:, 3:5]
    Pas = np.array(Pas)
    P = np.ascontiguousarray(Pas[:, :nx, :nx])
    p = np.ascontiguousarray(Pas[:, :nx, ia])
    Hs = np.array(Hs)
    # Gains of the stages solved without clamping, all at once: [K k] = -Q_uu^{-1} [Q_uz Q_u].
    free = ~done
    if free.any():
        G = -np.linalg.solve(Hs[free][:, iu:, iu:], Hs[free][:, iu:, :iu])
        K[free] = G[:, :, :nx]
        k[free] = G[:, :, ia]
    Qu = Hs[:, iu:, ia]
    Quu = Hs[:, iu:, iu:]
    d1 = float(np.einsum("ni,ni->", k, Qu))
    d2 = float(0.5 * np.einsum("ni,nij,nj->", k, Quu, k))
    return BackwardPassResult(K=K, k=k, P=P, p=p, expected_decrease=(d1, d2), clamped=clamped)


def backward_pass_reference(A, B, Q, q, R, r, QN, qN, *, S=None, c=None, reg: float = 0.0,
                            du_lo=None, du_hi=None) -> BackwardPassResult:
    """The plain recursion of the module docstring, one LAPACK call per stage.

    Same arguments and result as :func:`backward_pass`; any ``nu``.  It is the
    slow, obviously-correct reference the fast path is tested against.
    """
    A = np.asarray(A, float)
    B = np.asarray(B, float)
    N, nx, nu = B.shape
    bounded = du_lo is not None
    K = np.zeros((N, nu, nx))
    k = np.zeros((N, nu))
    P = np.zeros((N + 1, nx, nx))
    p = np.zeros((N + 1, nx))
    clamped = np.zeros((N, nu), dtype=bool)
    P[N] = QN
    p[N] = qN
    d1 = d2 = 0.0
    eye_u = np.eye(nu)
    for n in range(N - 1, -1, -1):
        An, Bn, Pn = A[n], B[n], P[n + 1]
        pn = p[n + 1] if c is None else p[n + 1] + Pn @ c[n]
        PA = Pn @ An
        PB = Pn @ Bn
        Qzz = Q[n] + An.T @ PA
        Quu = R[n] + Bn.T @ PB + reg * eye_u
        Quz = Bn.T @ PA if S is None else S[n] + Bn.T @ PA
        Qz = q[n] + An.T @ pn
        Qu = r[n] + Bn.T @ pn
        try:
            L = np.linalg.cholesky(Quu)
        except np.linalg.LinAlgError:
            raise NotPositiveDefinite(n) from None
        if bounded:
            kn, cl = box_qp(Quu, Qu, du_lo[n], du_hi[n])
            Kn = np.zeros((nu, nx))
            free = ~cl
            if free.any():
                Kn[free] = -np.linalg.solve(Quu[np.ix_(free, free)], Quz[free])
            clamped[n] = cl
        else:
            Linv = np.linalg.inv(L)
            Quu_inv = Linv.T @ Linv
            Kn = -Quu_inv @ Quz
            kn = -Quu_inv @ Qu
        K[n], k[n] = Kn, kn
        KtQuu = Kn.T @ Quu
        Pnew = Qzz + KtQuu @ Kn + Kn.T @ Quz + Quz.T @ Kn
        P[n] = 0.5 * (Pnew + Pnew.T)
        p[n] = Qz + KtQuu @ kn + Kn.T @ Qu + Quz.T @ kn
        d1 += float(kn @ Qu)
        d2 += float(0.5 * kn @ Quu @ kn)
    return BackwardPassResult(K=K, k=k, P=P, p=p, expected_decrease=(d1, d2), clamped=clamped)


# --- Optional compiled kernel -------------------------------------------------------
# With numba installed (the ``fast`` extra) the nu = 2 recursion runs as one compiled
# loop: the same arithmetic as backward_pass_reference, about 1.5 Mflop for N = 1000,
# a fraction of a millisecond instead of ~10 ms of numpy calls.  QUADSIM_NO_NUMBA=1
# forces the numpy path (the tests compare both against the reference).
import os as _os

try:
    if _os.environ.get("QUADSIM_NO_NUMBA"):
        raise ImportError("disabled by QUADSIM_NO_NUMBA")
    import numba as _nb
except ImportError:  # pragma: no cover - depends on the environment
    _nb = None


def _compiled_kernel():
    """The numba kernel, or None without numba (module-level so numba can cache it on disk)."""
    return _kernel_compiled if _nb is not None else None


if _nb is not None:
    @_nb.njit(cache=True)
    def _box2_compiled(h11, h12, h22, g1, g2, lo1, lo2, hi1, hi2):
        det = h11 * h22 - h12 * h12
        x1 = (h12 * g2 - h22 * g1) / det
        x2 = (h12 * g1 - h11 * g2) / det
        if lo1 <= x1 <= hi1 and lo2 <= x2 <= hi2:
            return x1, x2, False, False
        bf, b1x, b2x = np.inf, 0.0, 0.0
        for j in range(2):
            b1 = lo1 if j == 0 else hi1
            y2 = min(max(-(g2 + h12 * b1) / h22, lo2), hi2)
            f = 0.5 * h11 * b1 * b1 + h12 * b1 * y2 + 0.5 * h22 * y2 * y2 + g1 * b1 + g2 * y2
            if f < bf:
                bf, b1x, b2x = f, b1, y2
        for j in range(2):
            b2 = lo2 if j == 0 else hi2
            y1 = min(max(-(g1 + h12 * b2) / h11, lo1), hi1)
            f = 0.5 * h11 * y1 * y1 + h12 * y1 * b2 + 0.5 * h22 * b2 * b2 + g1 * y1 + g2 * b2
            if f < bf:
                bf, b1x, b2x = f, y1, b2
        x1, x2 = b1x, b2x
        gr1 = h11 * x1 + h12 * x2 + g1
        gr2 = h12 * x1 + h22 * x2 + g2
        tol = 1e-12
        c1 = (x1 <= lo1 + tol and gr1 > 0.0) or (x1 >= hi1 - tol and gr1 < 0.0)
        c2 = (x2 <= lo2 + tol and gr2 > 0.0) or (x2 >= hi2 - tol and gr2 < 0.0)
        return x1, x2, c1, c2

    @_nb.njit(cache=True)
    def _kernel_compiled(A, B, Q, q, R, r, QN, qN, S, c, reg, lo, hi, bounded, K, k, P, p, clamped):
        N, nx = A.shape[0], A.shape[1]
        P[N] = QN
        p[N] = qN
        PA = np.empty((nx, nx))
        PB = np.empty((nx, 2))
        pn = np.empty(nx)
        Qzz = np.empty((nx, nx))
        Quz = np.empty((2, nx))
        Qz = np.empty(nx)
        d1 = 0.0
        d2 = 0.0
        for n in range(N - 1, -1, -1):
            Pn = P[n + 1]
            An = A[n]
            Bn = B[n]
            for i in range(nx):
                s_ = p[n + 1, i]
                for j in range(nx):
                    s_ += Pn[i, j] * c[n, j]
                pn[i] = s_
                for j in range(nx):
                    s_ = 0.0
                    for m in range(nx):
                        s_ += Pn[i, m] * An[m, j]
                    PA[i, j] = s_
                for j in range(2):
                    s_ = 0.0
                    for m in range(nx):
                        s_ += Pn[i, m] * Bn[m, j]
                    PB[i, j] = s_
            for i in range(nx):
                for j in range(nx):
                    s_ = Q[n, i, j]
                    for m in range(nx):
                        s_ += An[m, i] * PA[m, j]
                    Qzz[i, j] = s_
                s_ = q[n, i]
                for m in range(nx):
                    s_ += An[m, i] * pn[m]
                Qz[i] = s_
            for i in range(2):
                for j in range(nx):
                    s_ = S[n, i, j]
                    for m in range(nx):
                        s_ += Bn[m, i] * PA[m, j]
                    Quz[i, j] = s_
            h = np.empty((2, 2))
            g = np.empty(2)
            for i in range(2):
                for j in range(2):
                    s_ = R[n, i, j]
                    for m in range(nx):
                        s_ += Bn[m, i] * PB[m, j]
                    h[i, j] = s_
                h[i, i] += reg
                s_ = r[n, i]
                for m in range(nx):
                    s_ += Bn[m, i] * pn[m]
                g[i] = s_
            h11, h12, h22 = h[0, 0], h[0, 1], h[1, 1]
            if not h11 > 0.0:
                return n, d1, d2
            l11 = np.sqrt(h11)
            l21 = h12 / l11
            s22 = h22 - l21 * l21
            if not s22 > 0.0:
                return n, d1, d2
            if bounded:
                k1, k2, c1, c2 = _box2_compiled(h11, h12, h22, g[0], g[1], lo[n, 0], lo[n, 1], hi[n, 0], hi[n, 1])
            else:
                det = h11 * h22 - h12 * h12
                k1 = (h12 * g[1] - h22 * g[0]) / det
                k2 = (h12 * g[0] - h11 * g[1]) / det
                c1 = False
                c2 = False
            clamped[n, 0] = c1
            clamped[n, 1] = c2
            k[n, 0] = k1
            k[n, 1] = k2
            Kn = K[n]
            if not c1 and not c2:
                det = h11 * h22 - h12 * h12
                for j in range(nx):
                    Kn[0, j] = -(h22 * Quz[0, j] - h12 * Quz[1, j]) / det
                    Kn[1, j] = -(h11 * Quz[1, j] - h12 * Quz[0, j]) / det
            elif c1 and not c2:
                for j in range(nx):
                    Kn[0, j] = 0.0
                    Kn[1, j] = -Quz[1, j] / h22
            elif c2 and not c1:
                for j in range(nx):
                    Kn[0, j] = -Quz[0, j] / h11
                    Kn[1, j] = 0.0
            else:
                for j in range(nx):
                    Kn[0, j] = 0.0
                    Kn[1, j] = 0.0
            # General updates (as the reference): P = Qzz + K'Quu K + K'Quz + Quz'K,
            # p = Qz + K'Quu k + K'Qu + Quz'k; symmetrized.
            hk1 = h11 * k1 + h12 * k2 + g[0]
            hk2 = h12 * k1 + h22 * k2 + g[1]
            for i in range(nx):
                a0 = h11 * Kn[0, i] + h12 * Kn[1, i]  # (Quu K)[:, i]
                a1 = h12 * Kn[0, i] + h22 * Kn[1, i]
                for j in range(i, nx):
                    v = (Qzz[i, j] + Kn[0, j] * a0 + Kn[1, j] * a1
                         + Kn[0, i] * Quz[0, j] + Kn[1, i] * Quz[1, j]
                         + Quz[0, i] * Kn[0, j] + Quz[1, i] * Kn[1, j])
                    w = (Qzz[j, i] + Kn[0, i] * (h11 * Kn[0, j] + h12 * Kn[1, j])
                         + Kn[1, i] * (h12 * Kn[0, j] + h22 * Kn[1, j])
                         + Kn[0, j] * Quz[0, i] + Kn[1, j] * Quz[1, i]
                         + Quz[0, j] * Kn[0, i] + Quz[1, j] * Kn[1, i])
                    P[n, i, j] = 0.5 * (v + w)
                    P[n, j, i] = 0.5 * (v + w)
                p[n, i] = Qz[i] + Kn[0, i] * hk1 + Kn[1, i] * hk2 + Quz[0, i] * k1 + Quz[1, i] * k2
            d1 += k1 * g[0] + k2 * g[1]
            d2 += 0.5 * (h11 * k1 * k1 + 2.0 * h12 * k1 * k2 + h22 * k2 * k2)
        return -1, d1, d2




def _backward_pass_compiled(kernel, A, B, Q, q, R, r, QN, qN, S, c, reg, du_lo, du_hi):
    N, nx, nu = B.shape
    f = np.ascontiguousarray
    Sx = np.zeros((N, nu, nx)) if S is None else f(np.asarray(S, float))
    cx = np.zeros((N, nx)) if c is None else f(np.asarray(c, float))
    bounded = du_lo is not None
    lo = f(np.asarray(du_lo, float)) if bounded else np.zeros((N, nu))
    hi = f(np.asarray(du_hi, float)) if bounded else np.zeros((N, nu))
    K = np.zeros((N, nu, nx))
    k = np.zeros((N, nu))
    P = np.zeros((N + 1, nx, nx))
    p = np.zeros((N + 1, nx))
    clamped = np.zeros((N, nu), dtype=np.bool_)
    stage, d1, d2 = kernel(f(A), f(B), f(np.broadcast_to(Q, (N, nx, nx))), f(_as_stack(q, N, (nx,))),
                           f(np.broadcast_to(R, (N, nu, nu))), f(_as_stack(r, N, (nu,))),
                           f(np.asarray(QN, float)), f(np.asarray(qN, float)), Sx, cx, float(reg),
                           lo, hi, bounded, K, k, P, p, clamped)
    if stage >= 0:
        raise NotPositiveDefinite(int(stage))
    return BackwardPassResult(K=K, k=k, P=P, p=p, expected_decrease=(float(d1), float(d2)),
                              clamped=clamped)
