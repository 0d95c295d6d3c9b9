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
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["BackwardPassResult", "backward_pass", "box_qp", "NotPositiveDefinite"]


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


def backward_pass(A, B, Q, q, R, r, QN, qN, *, S=None, c=None, reg: float = 0.0,
                  du_lo=None, du_hi=None) -> BackwardPassResult:
    """Backward Riccati recursion with affine terms and optional control bounds.

    Args:
        A: ``[N, nx, nx]``; B: ``[N, nx, nu]``.
        Q: ``[N, nx, nx]``; q: ``[N, nx]``; R: ``[N, nu, nu]``; r: ``[N, nu]``.
        QN: ``[nx, nx]``; qN: ``[nx]``.
        S: ``[N, nu, nx]`` cross terms (default zero).
        c: ``[N, nx]`` dynamics offsets (default zero).
        reg: added to the diagonal of ``Q_uu``.
        du_lo, du_hi: ``[N, nu]`` bounds on ``du`` (both or neither).

    Raises:
        NotPositiveDefinite: when ``Q_uu + reg I`` is not positive definite.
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
