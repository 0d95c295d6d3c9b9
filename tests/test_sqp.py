"""SQP on problems with independent answers: the rotating vector's closed form
(seed 003, Exercise 2), an LQR problem against the Riccati pass, and the KKT
conditions of box- and nonlinearly-constrained solutions."""

from dataclasses import replace

import numpy as np
import pytest

from controllers.riccati import backward_pass
from support import double_integrator
from controllers.sqp import (OCP, SQP, QuadraticCost, SQPOptions, SQPStatus, StageConstraint,
                             rotating_vector_ocp)

TIGHT = SQPOptions(tol_stationarity=1e-10, tol_feasibility=1e-10, tol_complementarity=1e-10,
                   qp_eps_abs=1e-11)


@pytest.mark.parametrize("N", [2, 50, 2021])
def test_rotating_vector_closed_form(N):
    """u_k = pi / (2N) to 1e-8 (seed 003, Exercise 2); N = 2021 takes ~5-15 s."""
    ocp = rotating_vector_ocp(N)
    res = SQP(TIGHT).solve(ocp, None, np.full((N, 1), 1.0 / N))
    assert res.status is SQPStatus.CONVERGED
    assert np.max(np.abs(res.u[:, 0] - np.pi / (2 * N))) < 1e-8
    assert res.kkt.converged
    assert res.kkt.stationarity <= 1e-10 and res.kkt.feasibility <= 1e-10
    np.testing.assert_allclose(res.z[-1], [0.0, 1.0], atol=1e-10)


def test_filter_accepts_full_steps_near_the_solution():
    """Newton-type steps: once the KKT residuals are small, every step is a full step."""
    ocp = rotating_vector_ocp(50)
    res = SQP(TIGHT).solve(ocp, None, np.full((50, 1), 1.0 / 50))
    near = [e for e in res.log if e.stationarity < 1e-2 and e.iteration < len(res.log) - 1]
    assert near, "no iterate near the solution"
    assert all(e.step == 1.0 for e in near)
    # and quadratic-type convergence: the last residuals fall much faster than linearly
    st = [e.stationarity for e in res.log if e.stationarity > 0]
    assert st[-1] < 1e-3 * st[-3]


def test_infeasible_linearization_is_reported_not_returned():
    """x_N = (0, 1) as two equalities from a rollout on the circle: the first QP is infeasible."""
    ocp = rotating_vector_ocp(10)
    zl, zh = ocp.z_lo.copy(), ocp.z_hi.copy()
    zl[-1] = zh[-1] = [0.0, 1.0]
    bad = ocp.replace(z_lo=zl, z_hi=zh)
    u0 = np.zeros((10, 1))
    res = SQP(TIGHT).solve(bad, None, u0)
    assert res.status in (SQPStatus.INFEASIBLE, SQPStatus.QP_FAILED)
    assert not res.ok
    np.testing.assert_array_equal(res.u, u0)          # the last accepted iterate, untouched


def test_gauss_newton_reaches_the_same_point():
    ocp = rotating_vector_ocp(2, exact=False)
    res = SQP(TIGHT).solve(ocp, None, np.full((2, 1), 0.5))
    assert res.status is SQPStatus.CONVERGED
    assert np.max(np.abs(res.u[:, 0] - np.pi / 4)) < 1e-8


_double_integrator = double_integrator


def test_lqr_matches_riccati():
    N = 30
    A, B, f, jac = _double_integrator(N)
    rng = np.random.default_rng(0)
    Q = np.diag([3.0, 0.5])
    R = np.array([[0.2]])
    zref = rng.normal(size=(N + 1, 2))
    cost = QuadraticCost(Q=np.broadcast_to(Q, (N + 1, 2, 2)), zref=zref,
                         R=np.broadcast_to(R, (N, 1, 1)), uref=np.zeros((N, 1)))
    x0 = np.array([1.0, -0.5])
    res = SQP(TIGHT).solve(OCP(f, jac, cost, x0=x0))
    assert res.status is SQPStatus.CONVERGED
    # reference: the Riccati pass on the same problem in absolute coordinates
    bp = backward_pass(np.broadcast_to(A, (N, 2, 2)), np.broadcast_to(B, (N, 2, 1)),
                       np.broadcast_to(Q, (N, 2, 2)), -(zref[:N] @ Q), np.broadcast_to(R, (N, 1, 1)),
                       np.zeros((N, 1)), Q, -Q @ zref[N])
    z = x0.copy()
    for k in range(N):
        u = bp.K[k] @ z + bp.k[k]
        np.testing.assert_allclose(res.u[k], u, atol=1e-8)
        z = A @ z + B @ u


def test_constrained_kkt_and_bounds():
    """Box, linear and nonlinear constraints active: the result satisfies them and its KKT residuals."""
    N = 40
    A, B, f, jac = _double_integrator(N)
    cost = QuadraticCost(Q=np.tile([10.0, 0.1], (N + 1, 1)), zref=np.tile([2.0, 0.0], (N + 1, 1)),
                         R=np.full((N, 1), 0.01), uref=np.zeros((N, 1)))

    def circ(z, u, k):          # z0^2 + z1^2 <= 2.25 (nonlinear)
        return (z[:, 0] ** 2 + z[:, 1] ** 2 - 2.25)[:, None]

    def circ_jac(z, u, k):
        return 2 * z[:, None, :], np.zeros((len(k), 1, 1))

    def circ_hess(z, u, k, mu):
        M = len(k)
        return 2 * mu[:, :1, None] * np.eye(2), np.zeros((M, 2, 1)), np.zeros((M, 1, 1))

    ocp = OCP(f, jac, cost, x0=[0.0, 0.0], u_lo=-2.0, u_hi=2.0, z_hi=[np.inf, 1.0],
              constraints=(StageConstraint.nonlinear(circ, circ_jac, np.arange(1, N + 1), hess=circ_hess,
                                                     name="disc"),
                           StageConstraint.linear([[0.0, 1.0]], [[0.1]], -0.8, np.inf, np.arange(N))))
    res = SQP(TIGHT).solve(ocp)
    assert res.status is SQPStatus.CONVERGED, res.log[-1]
    assert res.kkt.stationarity < 1e-10 and res.kkt.feasibility < 1e-10
    assert np.all(res.u <= 2 + 1e-9) and np.all(res.u >= -2 - 1e-9)
    assert np.all(res.z[:, 0] ** 2 + res.z[:, 1] ** 2 <= 2.25 + 1e-9)
    assert np.max(res.z[:, 0] ** 2 + res.z[:, 1] ** 2) > 2.25 - 1e-6      # the disc is active
    assert np.all(res.z[1:, 1] <= 1 + 1e-9)
    np.testing.assert_allclose(res.z[1:], f(res.z[:-1], res.u, None), atol=1e-10)


def _soft_floor_problem():
    """A double integrator below a soft floor ``x >= 0`` that cannot hold at first."""
    N = 20
    A, B, f, jac = _double_integrator(N)
    cost = QuadraticCost(Q=np.tile([1.0, 0.1], (N + 1, 1)), zref=np.tile([-1.0, 0.0], (N + 1, 1)),
                         R=np.full((N, 1), 0.01), uref=np.zeros((N, 1)))
    floor = StageConstraint.linear([[1.0, 0.0]], [[0.0]], 0.0, np.inf, np.arange(1, N + 1), soft=100.0)
    ocp = OCP(f, jac, cost, x0=[-0.05, -0.5], u_lo=-5.0, u_hi=5.0, constraints=(floor,))
    # multipliers of size rho = 100: KKT tolerances 1e-8 (relative 1e-10)
    opts = SQPOptions(tol_stationarity=1e-8, tol_feasibility=1e-8, tol_complementarity=1e-8, qp_eps_abs=1e-11)
    return ocp, f, opts


def test_soft_constraint_is_an_exact_penalty_and_never_infeasible():
    """A soft lower bound that cannot hold (x0 below it): the QPs stay feasible, the
    violation is the least the dynamics allow; a bound that can hold is met exactly."""
    ocp, f, opts = _soft_floor_problem()
    for mode in ("elastic", "slack"):
        res = SQP(opts, soft_mode=mode).solve(ocp)
        assert res.status is SQPStatus.CONVERGED, (mode, res.log[-1])
        # with full thrust upwards from the start the position is the least negative reachable
        best = f(np.array([[-0.05, -0.5]]), np.full((1, 1), 5.0), None)[0]
        np.testing.assert_allclose(res.u[0], [5.0], atol=1e-7)
        np.testing.assert_allclose(res.z[1], best, atol=1e-7)
        assert np.all(res.z[-5:, 0] >= -1e-7)          # later the bound holds (and is active)
        assert np.min(res.z[-5:, 0]) < 1e-6


def test_elastic_retry_skips_failed_hard_attempts_with_the_same_answer():
    """The soft floor above cannot hold: after its first failed hard attempt the next QPs
    go straight to the slack QP (fewer QPs) and the SQP ends at the same point."""
    ocp, _, opts = _soft_floor_problem()
    every, retry = SQP(opts, elastic_retry=0), SQP(opts)
    for _ in range(3):                                     # e.g. three MPC re-solves of one shape
        r0, r1 = every.solve(ocp), retry.solve(ocp)
        assert r0.status is SQPStatus.CONVERGED and r1.status is SQPStatus.CONVERGED
        np.testing.assert_allclose(r1.z, r0.z, atol=1e-7)
        np.testing.assert_allclose(r1.u, r0.u, atol=1e-7)
    assert every.elastic_fallbacks == 3                    # each re-solve tried the hard rows and failed
    assert retry.elastic_fallbacks == 1                    # only the first one did


def test_elastic_retry_survives_screening_that_changes_the_row_count():
    """With screening the QPs of one problem have different row counts; a failed hard
    attempt is still remembered for the next QPs of that problem (its variables and slacks)."""
    ocp, _, opts = _soft_floor_problem()
    N = ocp.N
    speed = StageConstraint.linear([[0.0, 1.0]], [[0.0]], -0.8, 0.8, np.arange(1, N + 1), screen=0.3)
    ocp = replace(ocp, constraints=ocp.constraints + (speed,))
    ref = SQP(opts, screen=True, elastic_retry=0)
    sqp = SQP(opts, screen=True)
    lay = sqp._layout(ocp)
    rows = []
    for c in (0.0, 1.0, 2.0):                              # three re-solves from different guesses
        u0 = np.full((N, 1), c)
        z0 = np.empty((N + 1, 2))
        z0[0] = ocp.x0
        for k in range(N):
            z0[k + 1] = ocp.dynamics(z0[k:k + 1], u0[k:k + 1], np.array([k]))[0]
        rows.append(len(sqp._screened(lay, sqp._point(ocp, lay, z0, u0))["ineq"]))
        r0, r1 = ref.solve(ocp, z0, u0), sqp.solve(ocp, z0, u0)
        assert r0.status is SQPStatus.CONVERGED and r1.status is SQPStatus.CONVERGED, r1.log[-1]
        np.testing.assert_allclose(r1.z, r0.z, atol=1e-7)
    assert len(set(rows)) == 3                              # their first QPs differ in size
    assert ref.elastic_fallbacks == 3 and sqp.elastic_fallbacks == 1


def test_screening_keeps_the_solution_and_drops_only_far_rows():
    """Rows far from their bounds may be left out of the QPs (a working set): the converged
    point is the same as with every row, and exactly the rows within the margin are kept."""
    N = 40
    A, B, f, jac = _double_integrator(N)
    cost = QuadraticCost(Q=np.tile([10.0, 0.1], (N + 1, 1)), zref=np.tile([2.0, 0.0], (N + 1, 1)),
                         R=np.full((N, 1), 0.01), uref=np.zeros((N, 1)))
    speed = StageConstraint.linear([[0.0, 1.0]], [[0.0]], -0.3, 0.3, np.arange(1, N + 1), screen=0.1)
    far = StageConstraint.linear([[1.0, 0.0]], [[0.0]], -50.0, 50.0, np.arange(1, N + 1), screen=1.0)
    ocp = OCP(f, jac, cost, x0=[0.0, 0.0], u_lo=-2.0, u_hi=2.0, constraints=(speed, far))
    full = SQP(TIGHT).solve(ocp)
    sqp = SQP(TIGHT, screen=True)
    res = sqp.solve(ocp)
    assert full.status is SQPStatus.CONVERGED and res.status is SQPStatus.CONVERGED, res.log[-1]
    np.testing.assert_allclose(res.z, full.z, atol=1e-7)
    assert np.max(np.abs(res.z[1:, 1])) > 0.3 - 1e-6 and np.all(np.abs(res.z[1:, 1]) <= 0.3 + 1e-8)
    lay = sqp._layout(ocp)
    pt = sqp._point(ocp, lay, res.z, res.u)
    kept = sqp._screened(lay, pt)["ineq"]
    group = lay["keys"][:, 0]
    assert not np.any(group[kept] == 1)                   # |x| <= 50 is far everywhere: never in the QP
    near = np.nonzero((group == 0) & (0.3 - np.abs(pt.rows) <= 0.1))[0]
    assert len(near) > 0
    np.testing.assert_array_equal(np.sort(kept), near)   # exactly the speed rows within 0.1 of a bound


def test_warm_start_from_the_shifted_solution():
    """Re-solving one stage later from the shifted solution converges in few iterations."""
    N = 30
    A, B, f, jac = _double_integrator(N + 1)
    zr = np.stack([np.sin(0.2 * np.arange(N + 2)), 0.2 * np.cos(0.2 * np.arange(N + 2))], axis=1)

    def ocp_at(i, x0):
        cost = QuadraticCost(Q=np.tile([10.0, 1.0], (N + 1, 1)), zref=zr[i:i + N + 1],
                             R=np.full((N, 1), 0.01), uref=np.zeros((N, 1)))
        return OCP(f, jac, cost, x0=x0, u_lo=-0.5, u_hi=0.5)

    sol = SQP(TIGHT)
    r0 = sol.solve(ocp_at(0, zr[0]))
    z, u, duals = r0.shifted(f)
    np.testing.assert_allclose(z[:-1], r0.z[1:])
    r1 = sol.solve(ocp_at(1, r0.z[1]), z, u, duals=duals)
    cold = SQP(TIGHT).solve(ocp_at(1, r0.z[1]))
    assert r1.status is SQPStatus.CONVERGED and cold.status is SQPStatus.CONVERGED
    np.testing.assert_allclose(r1.u, cold.u, atol=1e-7)
    assert r1.iterations <= cold.iterations


def test_fd_dynamics_hessian_matches_the_analytic_one():
    from controllers.sqp import fd_dynamics_hessian

    ocp = rotating_vector_ocp(5)
    rng = np.random.default_rng(1)
    z, u, lam = rng.normal(size=(5, 2)), rng.normal(size=(5, 1)), rng.normal(size=(5, 2))
    k = np.arange(5)
    exact = ocp.dynamics_hessian(z, u, k, lam)
    approx = fd_dynamics_hessian(ocp.jacobians)(z, u, k, lam)
    for a, b in zip(exact, approx):
        np.testing.assert_allclose(b, a, atol=1e-8)       # central differences, eps = 1e-5


def test_step_proximal_damps_the_step_and_keeps_the_solution():
    """``OCP.step_proximal``: a Levenberg-Marquardt term on the control step, in the QP's
    Hessian only: one iteration moves less than without it, and the SQP still converges to
    the same point (the term vanishes there)."""
    ocp, _, opts = _soft_floor_problem()
    damped = replace(ocp, step_proximal=0.1)
    ref = SQP(opts).solve(ocp)
    res = SQP(replace(opts, max_iter=400)).solve(damped)
    assert ref.status is SQPStatus.CONVERGED and res.status is SQPStatus.CONVERGED, res.log[-1]
    np.testing.assert_allclose(res.z, ref.z, atol=1e-7)
    steps = [np.linalg.norm(SQP(replace(opts, max_iter=1)).solve(replace(ocp, step_proximal=w)).u)
             for w in (0.0, 0.1, 1.0, 10.0)]                # from u = 0: the first step itself
    assert all(b < a for a, b in zip(steps, steps[1:])), steps
