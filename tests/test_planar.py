"""The analytic planar model: Jacobians against finite differences, hover, the seeds' Part-1 facts."""

import numpy as np
import pytest

from quadsim import planar
from quadsim.params import get_params

P = get_params("ilqr2022")


def fd_jacobians(z, u, p, method, eps=1e-6):
    A = np.zeros((6, 6))
    B = np.zeros((6, 2))
    for j in range(6):
        dz = np.zeros(6)
        dz[j] = eps
        A[:, j] = (planar.discrete_step(z + dz, u, p, method) - planar.discrete_step(z - dz, u, p, method)) / (2 * eps)
    for j in range(2):
        du = np.zeros(2)
        du[j] = eps
        B[:, j] = (planar.discrete_step(z, u + du, p, method) - planar.discrete_step(z, u - du, p, method)) / (2 * eps)
    return A, B


@pytest.mark.parametrize("method", ["euler", "rk4"])
def test_jacobians_match_central_differences(method):
    rng = np.random.default_rng(1)
    for _ in range(5):
        z = rng.normal(size=6)
        u = rng.uniform(0, 10, size=2)
        A, B = planar.jacobians(z, u, P, method)
        Af, Bf = fd_jacobians(z, u, P, method)
        # central differences at eps = 1e-6 are accurate to ~1e-9 on these O(1) derivatives
        np.testing.assert_allclose(A, Af, atol=1e-8)
        np.testing.assert_allclose(B, Bf, atol=1e-8)


def test_batched_over_leading_axes():
    rng = np.random.default_rng(2)
    z = rng.normal(size=(4, 3, 6))
    u = rng.uniform(0, 10, size=(4, 3, 2))
    f = planar.dynamics(z, u, P)
    A, B = planar.jacobians(z, u, P)
    assert f.shape == (4, 3, 6) and A.shape == (4, 3, 6, 6) and B.shape == (4, 3, 6, 2)
    np.testing.assert_array_equal(f[2, 1], planar.dynamics(z[2, 1], u[2, 1], P))
    np.testing.assert_array_equal(A[3, 0], planar.jacobians(z[3, 0], u[3, 0], P)[0])


def test_hover_is_an_equilibrium():
    for name in ("ilqr2022", "sqp2024"):
        p = get_params(name)
        u = planar.hover_control(p)
        assert u[0] == pytest.approx(p.mass * p.gravity / 2)
        np.testing.assert_allclose(planar.dynamics(np.zeros(6), u, p), 0.0, atol=1e-15)
        for method in ("euler", "rk4"):
            np.testing.assert_allclose(planar.discrete_step(np.zeros(6), u, p, method), 0.0, atol=1e-15)


def test_drift_at_zero_tilt_keeps_vx_constant():
    z0 = np.array([0, 0.3, 0, 0, 0, 0.0])
    zs = planar.rollout(z0, np.tile(planar.hover_control(P), (500, 1)), P)
    np.testing.assert_allclose(zs[:, 1], 0.3, atol=1e-14)
    assert zs[-1, 0] == pytest.approx(0.3 * 500 * P.dt)
    np.testing.assert_allclose(zs[:, 2], 0.0, atol=1e-12)


def test_vertical_pose_cannot_be_held_at_rest():
    z = np.array([0, 0, 0, 0, np.pi / 2, 0])
    # for any admissible thrusts the vertical acceleration is -g at theta = pi/2
    for u in ([0, 0], [10, 10], [3, 7]):
        f = planar.dynamics(z, np.array(u, float), P)
        assert f[3] == pytest.approx(-P.gravity)
    # rest at theta = pi/2 needs zero horizontal thrust too, so nothing can cancel gravity
    u = planar.hover_control(P)
    assert not np.allclose(planar.dynamics(z, u, P), 0.0)


def test_unknown_integrator():
    with pytest.raises(ValueError, match="unknown integrator"):
        planar.discrete_step(np.zeros(6), np.zeros(2), P, "midpoint")
