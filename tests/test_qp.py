"""The QP builder and ProxSuite wrappers against independent references: a plain
rollout of the linear dynamics, the O(N^3) Hessian product, the core's box-QP
active-set solver, the QP's own KKT conditions, and the stacked sparse form."""

import numpy as np
import pytest

from controllers.qp import DenseQP, QPStatus, condense, condensed_cost, stage_rows
from controllers.riccati import box_qp
from support import double_integrator
from controllers.sqp import OCP, SQP, QuadraticCost, SQPOptions, SQPStatus, StageConstraint

RNG = np.random.default_rng(5)


def _random_lq(N=12, nx=4, nu=2):
    A = np.eye(nx) + 0.1 * RNG.normal(size=(N, nx, nx))
    B = 0.1 * RNG.normal(size=(N, nx, nu))
    c = 0.01 * RNG.normal(size=(N, nx))
    e0 = RNG.normal(size=nx)
    return A, B, c, e0


def test_condense_matches_rollout():
    A, B, c, e0 = _random_lq()
    N, nx, nu = B.shape
    Gam, w = condense(A, B, c, e0)
    du = RNG.normal(size=(N, nu))
    dz = e0.copy()
    for k in range(N + 1):
        np.testing.assert_allclose(Gam[k] @ du.reshape(-1) + w[k], dz, atol=1e-12)
        if k < N:
            dz = A[k] @ dz + B[k] @ du[k] + c[k]


def test_compiled_condensing_equals_the_numpy_path(monkeypatch):
    """The optional numba kernels (``fast`` extra) do the numpy path's arithmetic."""
    import controllers.qp as qp

    if qp._kernels is None:
        pytest.skip("numba not installed")
    A, B, c, e0 = _random_lq(N=30, nx=6, nu=2)
    N, nx, nu = B.shape
    Qd = RNG.uniform(0.1, 2.0, size=(N + 1, nx))
    gz = RNG.normal(size=(N + 1, nx))
    Rd = RNG.uniform(0.1, 1.0, size=(N, nu))
    gu = RNG.normal(size=(N, nu))
    Gam_c, w_c = condense(A, B, c, e0)
    H_c, g_c = condensed_cost(Gam_c, w_c, Qd, gz, Rd, gu, A=A, B=B)
    monkeypatch.setattr(qp, "_kernels", None)
    Gam_n, w_n = condense(A, B, c, e0)
    H_n, g_n = condensed_cost(Gam_n, w_n, Qd, gz, Rd, gu, A=A, B=B)
    # the same sums in the same order up to the compiler's fused operations
    np.testing.assert_allclose(Gam_c, Gam_n, rtol=1e-12, atol=1e-13)
    np.testing.assert_allclose(w_c, w_n, rtol=1e-12, atol=1e-13)
    np.testing.assert_allclose(H_c, H_n, rtol=1e-11, atol=1e-12)
    np.testing.assert_allclose(g_c, g_n, rtol=1e-11, atol=1e-12)


@pytest.mark.parametrize("full", [False, True])
def test_fast_condensed_hessian_equals_the_plain_product(full):
    A, B, c, e0 = _random_lq()
    N, nx, nu = B.shape
    Gam, w = condense(A, B, c, e0)
    if full:
        M = RNG.normal(size=(N + 1, nx, nx))
        Q = np.einsum("kij,klj->kil", M, M)
        Rm = RNG.normal(size=(N, nu, nu))
        R = np.einsum("kij,klj->kil", Rm, Rm) + np.eye(nu)
        S = 0.1 * RNG.normal(size=(N, nx, nu))
    else:
        Q, R, S = RNG.uniform(0.5, 2, (N + 1, nx)), RNG.uniform(0.5, 2, (N, nu)), None
    gz, gu = RNG.normal(size=(N + 1, nx)), RNG.normal(size=(N, nu))
    H1, g1 = condensed_cost(Gam, w, Q, gz, R, gu, S, A=A, B=B)
    H0, g0 = condensed_cost(Gam, w, Q, gz, R, gu, S)
    np.testing.assert_allclose(H1, H0, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(g1, g0, rtol=1e-12, atol=1e-12)
    # and the cost itself: the quadratic model equals the stage sum for a random du
    du = RNG.normal(size=N * nu)
    dz = (Gam.reshape(-1, N * nu) @ du).reshape(N + 1, nx) + w
    Qf = Q if full else np.einsum("ki,ij->kij", Q, np.eye(nx))
    Rf = R if full else np.einsum("ki,ij->kij", R, np.eye(nu))
    d = du.reshape(N, nu)
    stage = (0.5 * np.einsum("ki,kij,kj->", dz, Qf, dz) + np.sum(gz * dz)
             + 0.5 * np.einsum("ki,kij,kj->", d, Rf, d) + np.sum(gu * d))
    if S is not None:
        stage += np.einsum("ki,kij,kj->", dz[:N], S, d)
    const = (0.5 * np.einsum("ki,kij,kj->", w, Qf, w) + np.sum(gz * w)
             + (np.einsum("ki,kij,kj->", w[:N], S, np.zeros((N, nu))) if S is not None else 0.0))
    np.testing.assert_allclose(0.5 * du @ H1 @ du + g1 @ du + const, stage, rtol=1e-10)


def test_stage_rows_against_direct_evaluation():
    A, B, c, e0 = _random_lq()
    N, nx, nu = B.shape
    Gam, w = condense(A, B, c, e0)
    stages = np.array([0, 3, 7, N])
    Gz = RNG.normal(size=(4, nx))
    Gu = RNG.normal(size=(4, nu))
    Gu[-1] = 0.0
    C = stage_rows(Gam, stages, Gz, Gu)
    du = RNG.normal(size=(N, nu))
    dz = (Gam.reshape(-1, N * nu) @ du.reshape(-1)).reshape(N + 1, nx)
    due = np.vstack([du, np.zeros((1, nu))])
    np.testing.assert_allclose(C @ du.reshape(-1), np.einsum("mi,mi->m", Gz, dz[stages])
                               + np.einsum("mi,mi->m", Gu, due[stages]), atol=1e-12)


def test_box_qp_matches_the_active_set_reference_and_kkt():
    n = 8
    M = RNG.normal(size=(n, n))
    H = M @ M.T + np.eye(n)
    g = 3 * RNG.normal(size=n)
    lo, hi = -np.ones(n), np.ones(n)
    qp = DenseQP(eps_abs=1e-11)
    res = qp.solve(H, g, np.zeros((0, n)), np.zeros(0), np.zeros(0), lo, hi)
    assert res.status is QPStatus.SOLVED
    ref, clamped = box_qp(H, g, lo, hi)
    assert clamped.any()                                  # some bounds active
    np.testing.assert_allclose(res.x, ref, atol=1e-8)
    np.testing.assert_allclose(H @ res.x + g + res.z_box, 0.0, atol=1e-8)
    # signed multipliers: positive on upper bounds, negative on lower ones
    assert np.all(res.z_box[res.x > 1 - 1e-7] >= -1e-9) and np.all(res.z_box[res.x < -1 + 1e-7] <= 1e-9)


def test_update_reuses_the_object_and_equals_a_fresh_solve():
    n, m = 10, 4
    M = RNG.normal(size=(n, n))
    H = M @ M.T + np.eye(n)
    C = RNG.normal(size=(m, n))
    l, u = -np.ones(m), np.ones(m)
    lb, ub = np.full(n, -2.0), np.full(n, 2.0)
    qp = DenseQP(eps_abs=1e-10)
    qp.solve(H, RNG.normal(size=n), C, l, u, lb, ub)
    obj = qp._qp
    for _ in range(5):
        g = 2 * RNG.normal(size=n)
        r1 = qp.solve(H, g, C, l, u, lb, ub)
        assert qp._qp is obj
        r2 = DenseQP(eps_abs=1e-10).solve(H, g, C, l, u, lb, ub)
        assert r1.ok and r2.ok
        np.testing.assert_allclose(r1.x, r2.x, atol=1e-7)
        np.testing.assert_allclose(H @ r1.x + g + C.T @ r1.z + r1.z_box, 0.0, atol=1e-7)


def test_no_dual_guess_solves_where_an_explicit_zero_guess_stalls():
    """What we rely on: ProxSuite without a dual guess.  (Observed on this QP: an explicit
    all-zero dual warm start stalls ProxSuite 0.8 at max_iter.)"""
    H = np.array([[6.0, 1.0], [1.0, 3.0]])
    g = np.array([0.0, -1.0])
    C = np.array([[0.0, -0.5], [1.0, 0.5]])
    l = u = np.array([-1.0, 1.0])
    res = DenseQP(eps_abs=1e-9).solve(H, g, C, l, u, np.full(2, -np.inf), np.full(2, np.inf))
    assert res.status is QPStatus.SOLVED and res.iterations < 50
    np.testing.assert_allclose(res.x, [0.0, 2.0], atol=1e-8)


def test_sparse_stacked_backend_gives_the_same_solution():
    """The stacked (multiple-shooting) QP on ProxSuite sparse, the alternative we measured."""
    N = 15
    A, B, f, jac = double_integrator(N)

    cost = QuadraticCost(Q=np.tile([5.0, 0.1], (N + 1, 1)), zref=np.tile([1.0, 0.0], (N + 1, 1)),
                         R=np.full((N, 1), 0.01), uref=np.zeros((N, 1)))
    cap = StageConstraint.linear([[0.0, 1.0]], [[0.0]], -np.inf, 0.6, np.arange(1, N + 1))
    soft = StageConstraint.linear([[1.0, 0.0]], [[0.0]], -np.inf, 0.8, np.arange(1, N + 1), soft=50.0)
    ocp = OCP(f, jac, cost, x0=[0.0, 0.0], u_lo=-3.0, u_hi=3.0, constraints=(cap, soft))
    opts = SQPOptions(tol_stationarity=1e-8, tol_feasibility=1e-9, tol_complementarity=1e-8, qp_eps_abs=1e-10)
    dense = SQP(opts).solve(ocp)
    sparse = SQP(opts, backend="sparse").solve(ocp)
    assert dense.status is SQPStatus.CONVERGED and sparse.status is SQPStatus.CONVERGED
    np.testing.assert_allclose(sparse.u, dense.u, atol=1e-6)
    np.testing.assert_allclose(sparse.z, dense.z, atol=1e-6)
    assert np.max(dense.z[:, 1]) <= 0.6 + 1e-8


def test_stage_rows_gather_path_for_single_component_rows():
    A, B, c, e0 = _random_lq()
    N, nx, nu = B.shape
    Gam, _ = condense(A, B, c, e0)
    stages = np.array([1, 4, 4, N])
    Gz = np.zeros((4, nx))
    Gz[[0, 1, 2, 3], [2, 0, 3, 1]] = [1.0, -2.0, 0.5, 3.0]
    ref = np.einsum("mi,min->mn", Gz, Gam[stages])
    np.testing.assert_allclose(stage_rows(Gam, stages, Gz), ref, atol=1e-14)


def test_outer_and_inner_iteration_caps_bound_the_work():
    """ProxSuite's max_iter caps its outer iterations only; with max_iter_in as well the
    reported (inner) iterations stay within max_iter * (max_iter_in + 1)."""
    rng = np.random.default_rng(0)
    n, m = 30, 60
    H, g, C = np.eye(n), 10 * rng.normal(size=n), rng.normal(size=(m, n))
    args = (H, g, C, -0.1 * np.ones(m), 0.1 * np.ones(m), np.full(n, -np.inf), np.full(n, np.inf))
    full = DenseQP(eps_abs=1e-12).solve(*args)
    assert full.ok and full.iterations > 10
    outer_only = DenseQP(eps_abs=1e-12, max_iter=2).solve(*args)
    capped = DenseQP(eps_abs=1e-12, max_iter=2, max_iter_in=3).solve(*args)
    assert outer_only.status is QPStatus.MAX_ITER and outer_only.iterations > 2 * (3 + 1)
    assert capped.status is QPStatus.MAX_ITER and capped.iterations <= 2 * (3 + 1)
    qp = DenseQP(eps_abs=1e-12, max_iter=2, max_iter_in=3)
    qp.solve(*args)
    qp.max_iter, qp.max_iter_in = 1000, 1500      # caps changed on a live object apply
    again = qp.solve(*args)
    assert again.ok
    np.testing.assert_allclose(again.x, full.x, atol=1e-8)
