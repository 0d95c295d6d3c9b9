"""SQP on problems with independent answers: the rotating vector's closed form
(seed 003, Exercise 2), an LQR problem against the Riccati pass, and the KKT
conditions of box- and nonlinearly-constrained solutions."""

import numpy as np
import pytest

from controllers.riccati import backward_pass
from controllers.sqp import OCP, SQP, QuadraticCost, SQPOptions, SQPStatus, StageConstraint

TIGHT = SQPOptions(tol_stationarity=1e-10, tol_feasibility=1e-10, tol_complementarity=1e-10,
                   qp_eps_abs=1e-11)


def rotating_vector_ocp(N, alpha=1.0, beta=1.0, exact=True):
    """``x_{k+1} = R(u_k) x_k`` from (1, 0) to (0, 1), cost ``sum alpha |x_k|^2 + beta u_k^2``.

    The reachable set is the unit circle, so the terminal condition x_N = (0, 1)
    is written as ``x_N[0] = 0, x_N[1] >= 1/2`` (the same point; the two
    equalities would be linearly dependent in every linearization, LICQ fails).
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
        A = np.empty((len(k), 2, 2))
        A[:, 0, 0], A[:, 0, 1], A[:, 1, 0], A[:, 1, 1] = c, -s, s, c
        return A, np.einsum("kij,kj->ki", rot_prime(u), z)[:, :, None]

    def hess(z, u, k, lam):
        Hzu = np.einsum("ki,kij->kj", lam, rot_prime(u))[:, :, None]
        Huu = -np.einsum("ki,ki->k", lam, f(z, u, k))[:, None, None]
        return np.zeros((len(k), 2, 2)), Hzu, Huu

    cost = QuadraticCost(Q=np.full((N + 1, 2), 2 * alpha), zref=np.zeros((N + 1, 2)),
                         R=np.full((N, 1), 2 * beta), uref=np.zeros((N, 1)))
    zl = np.full((N + 1, 2), -np.inf)
    zh = np.full((N + 1, 2), np.inf)
    zl[N] = [0.0, 0.5]
    zh[N] = [0.0, np.inf]
    return OCP(f, jac, cost, x0=[1.0, 0.0], z_lo=zl, z_hi=zh, dynamics_hessian=hess if exact else None)


@pytest.mark.parametrize("N", [2, 50])
def test_rotating_vector_closed_form(N):
    ocp = rotating_vector_ocp(N)
    res = SQP(TIGHT).solve(ocp, None, np.full((N, 1), 1.0 / N))
    assert res.status is SQPStatus.CONVERGED
    assert np.max(np.abs(res.u[:, 0] - np.pi / (2 * N))) < 1e-8
    assert res.kkt.converged


def test_gauss_newton_reaches_the_same_point():
    ocp = rotating_vector_ocp(2, exact=False)
    res = SQP(TIGHT).solve(ocp, None, np.full((2, 1), 0.5))
    assert res.status is SQPStatus.CONVERGED
    assert np.max(np.abs(res.u[:, 0] - np.pi / 4)) < 1e-8


def _double_integrator(N, dt=0.1):
    A = np.array([[1.0, dt], [0.0, 1.0]])
    B = np.array([[0.5 * dt * dt], [dt]])

    def f(z, u, k):
        return z @ A.T + u @ B.T

    def jac(z, u, k):
        return np.broadcast_to(A, (len(k), 2, 2)), np.broadcast_to(B, (len(k), 2, 1))

    return A, B, f, jac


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
