"""The shared backward pass against independent references.

- the fast ``nu = 2`` paths (numpy, and the numba kernel when installed)
  against the plain recursion (``backward_pass_reference``), to rounding
  (1e-9 relative: the same arithmetic in a different order);
- a long horizon on a time-invariant system against the infinite-horizon LQR
  gain from scipy's discrete algebraic Riccati solver (1e-8);
- the affine LQ problem (offsets ``c``, cross terms ``S``) against its KKT
  system solved as one linear system (1e-8);
- the 2-D box QP against a brute-force search and its KKT conditions.
"""

import numpy as np
import pytest
import scipy.linalg

from controllers.riccati import (NotPositiveDefinite, _box_qp2, backward_pass,
                                 backward_pass_reference, box_qp)


def _random_problem(rng, N=60, nx=6, nu=2):
    A = np.eye(nx) + 0.05 * rng.normal(size=(N, nx, nx))
    B = 0.05 * rng.normal(size=(N, nx, nu))
    L = rng.normal(size=(N, nx, nx))
    Q = np.einsum("nij,nkj->nik", L, L) / nx
    q = rng.normal(size=(N, nx))
    R = np.broadcast_to(np.diag([0.3, 0.7]), (N, nu, nu)).copy()
    r = rng.normal(size=(N, nu))
    QN = 5.0 * np.eye(nx)
    qN = rng.normal(size=nx)
    S = 0.02 * rng.normal(size=(N, nu, nx))
    c = 0.01 * rng.normal(size=(N, nx))
    return A, B, Q, q, R, r, QN, qN, S, c


def _close(a, b, tol=1e-9):
    return np.max(np.abs(a - b)) <= tol * max(1.0, np.max(np.abs(b)))


@pytest.mark.parametrize("nx", [6, 8, 9], ids=["planar", "chardonnay", "planar+3 integrators"])
@pytest.mark.parametrize("compiled", [False, True], ids=["numpy", "numba"])
@pytest.mark.parametrize("case", ["plain", "affine", "regularized", "bounded", "bounded_affine"])
def test_fast_pass_equals_reference(case, compiled, nx):
    from controllers.riccati import _compiled_kernel

    if compiled and _compiled_kernel() is None:
        pytest.skip("numba is not installed (the optional 'fast' extra)")
    rng = np.random.default_rng(3)
    A, B, Q, q, R, r, QN, qN, S, c = _random_problem(rng, nx=nx)
    kw = {}
    if "affine" in case:
        kw.update(S=S, c=c)
    if case == "regularized":
        kw.update(reg=0.5)
    if "bounded" in case:
        N = len(B)
        kw.update(du_lo=-rng.uniform(0.0, 0.5, (N, 2)), du_hi=rng.uniform(0.0, 0.5, (N, 2)))
    fast = backward_pass(A, B, Q, q, R, r, QN, qN, compiled=compiled, **kw)
    ref = backward_pass_reference(A, B, Q, q, R, r, QN, qN, **kw)
    for name in ("K", "k", "P", "p"):
        assert _close(getattr(fast, name), getattr(ref, name)), name
    np.testing.assert_array_equal(fast.clamped, ref.clamped)
    np.testing.assert_allclose(fast.expected_decrease, ref.expected_decrease, rtol=1e-9)
    if "bounded" in case:
        assert fast.clamped.any() and not fast.clamped.all()  # the bounds do bind somewhere
        assert np.all(fast.k >= kw["du_lo"] - 1e-12) and np.all(fast.k <= kw["du_hi"] + 1e-12)


def test_long_horizon_gain_is_the_dare_lqr_gain():
    """Time-invariant problem, N = 3000 (30 s): K_0 -> -(R + B'PB)^{-1} B'PA with P from scipy's DARE."""
    from quadsim.params import get_params
    from quadsim.planar import hover_control, jacobians

    p = get_params("ilqr2022")
    A, B = jacobians(np.zeros(6), hover_control(p), p)
    Qd, Rd = np.diag([10.0, 1.0, 10.0, 1.0, 10.0, 1.0]), np.diag([1.0, 1.0])
    N = 3000
    bp = backward_pass(np.broadcast_to(A, (N, 6, 6)), np.broadcast_to(B, (N, 6, 2)),
                       np.broadcast_to(Qd, (N, 6, 6)), np.zeros((N, 6)),
                       np.broadcast_to(Rd, (N, 2, 2)), np.zeros((N, 2)), Qd, np.zeros(6))
    P = scipy.linalg.solve_discrete_are(A, B, Qd, Rd)
    K_lqr = -np.linalg.solve(Rd + B.T @ P @ B, B.T @ P @ A)
    np.testing.assert_allclose(bp.K[0], K_lqr, rtol=1e-8, atol=1e-8)
    np.testing.assert_allclose(bp.P[0], P, rtol=1e-8, atol=1e-8 * np.abs(P).max())


def test_affine_lq_solution_matches_its_kkt_system():
    """min sum stage costs s.t. dz_{n+1} = A dz + B du + c, dz_0 = 0, solved as one KKT system."""
    rng = np.random.default_rng(7)
    A, B, Q, q, R, r, QN, qN, S, c = _random_problem(rng, N=25)
    N, nx, nu = B.shape
    bp = backward_pass(A, B, Q, q, R, r, QN, qN, S=S, c=c)
    # Roll the policy out from dz_0 = 0 and compare with the KKT solution.
    dz = np.zeros((N + 1, nx))
    du = np.zeros((N, nu))
    for n in range(N):
        du[n] = bp.K[n] @ dz[n] + bp.k[n]
        dz[n + 1] = A[n] @ dz[n] + B[n] @ du[n] + c[n]
    # Variables w = [dz_1..dz_N, du_0..du_{N-1}] (dz_0 = 0 fixed).
    nzv, nuv = N * nx, N * nu
    H = np.zeros((nzv + nuv, nzv + nuv))
    g = np.zeros(nzv + nuv)
    for n in range(N):
        iu = slice(nzv + n * nu, nzv + (n + 1) * nu)
        H[iu, iu] = R[n]
        g[iu] = r[n]
        if n >= 1:
            iz = slice((n - 1) * nx, n * nx)
            H[iz, iz] = Q[n]
            g[iz] = q[n]
            H[iu, iz] = S[n]
            H[iz, iu] = S[n].T
    iz = slice((N - 1) * nx, N * nx)
    H[iz, iz] = QN
    g[iz] = qN
    E = np.zeros((nzv, nzv + nuv))
    e = np.zeros(nzv)
    for n in range(N):
        E[n * nx:(n + 1) * nx, n * nx:(n + 1) * nx] = np.eye(nx)
        E[n * nx:(n + 1) * nx, nzv + n * nu:nzv + (n + 1) * nu] = -B[n]
        if n >= 1:
            E[n * nx:(n + 1) * nx, (n - 1) * nx:n * nx] = -A[n]
        e[n * nx:(n + 1) * nx] = c[n]
    kkt = np.block([[H, E.T], [E, np.zeros((nzv, nzv))]])
    sol = np.linalg.solve(kkt, np.concatenate([-g, e]))
    np.testing.assert_allclose(dz[1:].ravel(), sol[:nzv], rtol=1e-8, atol=1e-8)
    np.testing.assert_allclose(du.ravel(), sol[nzv:nzv + nuv], rtol=1e-8, atol=1e-8)


def test_box_qp2_is_the_constrained_minimum():
    rng = np.random.default_rng(11)
    grid = np.linspace(0.0, 1.0, 401)
    for _ in range(40):
        L = rng.normal(size=(2, 2))
        H = L @ L.T + 0.1 * np.eye(2)
        g = rng.normal(size=2) * 3
        lo, hi = -rng.uniform(0.0, 1.0, 2), rng.uniform(0.0, 1.0, 2)
        x1, x2, c1, c2 = _box_qp2(H[0, 0], H[0, 1], H[1, 1], g[0], g[1], lo[0], lo[1], hi[0], hi[1])
        x = np.array([x1, x2])
        f = 0.5 * x @ H @ x + g @ x
        # brute force on a grid of the box: nothing is better than the solution
        X1, X2 = np.meshgrid(lo[0] + grid * (hi[0] - lo[0]), lo[1] + grid * (hi[1] - lo[1]))
        F = 0.5 * (H[0, 0] * X1**2 + 2 * H[0, 1] * X1 * X2 + H[1, 1] * X2**2) + g[0] * X1 + g[1] * X2
        assert f <= F.min() + 1e-12
        # KKT: the gradient vanishes on the free coordinates, points outwards on the clamped ones
        grad = H @ x + g
        for i, cl in enumerate((c1, c2)):
            if not cl:
                at_bound = min(x[i] - lo[i], hi[i] - x[i]) <= 1e-12
                assert abs(grad[i]) < 1e-9 or at_bound
        xr, clr = box_qp(H, g, lo, hi)
        np.testing.assert_allclose(x, xr, atol=1e-9)
        np.testing.assert_array_equal([c1, c2], clr)


def test_indefinite_control_hessian_is_reported_with_its_stage():
    rng = np.random.default_rng(5)
    A, B, Q, q, R, r, QN, qN, S, c = _random_problem(rng, N=10)
    R = R.copy()
    R[4] = -np.eye(2)
    for compiled in (False, True):
        with pytest.raises(NotPositiveDefinite, match="stage 4"):
            backward_pass(A, np.zeros_like(B), Q, q, R, r, QN, qN, compiled=compiled)
