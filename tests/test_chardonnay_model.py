"""The Chardonnay's analytic model: the course system, its identities, signs and Jacobians."""

import numpy as np
import pytest
from support import central_difference_jacobian

from quadsim import chardonnay as ch
from quadsim.mismatch import Mismatch
from quadsim.params import ChardonnayParams, get_params

P = get_params("chardonnay2021")
RNG = np.random.default_rng(6)
# random states near the manoeuvre's range: tilts up to ~1 rad, rates up to a few rad/s
X = RNG.normal(scale=[2, 2, 0.6, 2, 0.6, 2, 3, 1], size=(64, 8))
U = RNG.uniform(0, 80, size=(64, 2))
W = RNG.normal(scale=2, size=(64, 2))
PARAMS = [P, ChardonnayParams(md=1.3, mc=0.7, l=0.8, ld=0.6, J=0.4, CD=1.0, g=9.81)]


def test_hover_is_an_equilibrium_with_the_cup_weight_on_the_rod():
    u = ch.hover_control(P)
    assert ch.hover_thrust(P) == (P.md + P.mc) * P.g / 2 == 10.0
    np.testing.assert_array_equal(ch.dynamics(np.zeros(8), u, P), np.zeros(8))
    assert ch.rod_force(np.zeros(8), u, P) == pytest.approx(-P.mc * P.g, abs=1e-14)


@pytest.mark.parametrize("p", PARAMS)
def test_closed_form_equals_the_course_linear_system(p):
    ref = ch.solve_course_system(X, U, p, W)
    f = ch.dynamics(X, U, p, W)
    np.testing.assert_allclose(f[:, :6], ref[:, :6], atol=1e-11)
    np.testing.assert_allclose(ch.rod_force(X, U, p, W), ref[:, 6], atol=1e-11)
    np.testing.assert_array_equal(f[:, 6:], X[:, :2])  # rn' = vn, rd' = vd


@pytest.mark.parametrize("p", PARAMS)
def test_cup_specific_force_lies_along_the_rod(p):
    """mc (a_cup - g_vec) = F (sin a, cos a): the course model's own identity."""
    f = ch.dynamics(X, U, p, W)
    F = ch.rod_force(X, U, p, W)
    a = ch.cup_tilt(X)
    w = X[:, 3] + X[:, 5]
    add = f[:, 3] + f[:, 5]
    s, c = np.sin(a), np.cos(a)
    # second derivative of p_cup = p_drone - l (sin a, cos a)
    acc_n = f[:, 0] - p.l * (c * add - s * w**2)
    acc_d = f[:, 1] + p.l * (s * add + c * w**2)
    np.testing.assert_allclose(p.mc * acc_n, F * s, atol=1e-12 * np.abs(F).max())
    np.testing.assert_allclose(p.mc * (acc_d - p.g), F * c, atol=1e-12 * np.abs(F).max())
    # hence tan(alpha) = a_cup_n / (a_cup_d - g)
    np.testing.assert_allclose(np.tan(a), acc_n / (acc_d - p.g), rtol=1e-9)


def test_signs_of_design_md():
    h = ch.hover_thrust(P)
    # J theta'' = (T2 - T1) ld
    assert ch.dynamics(np.zeros(8), [h + 1, h - 1], P)[3] == pytest.approx(-2.0)
    # accelerating north needs theta < 0 (thrust along -(sin theta, cos theta))
    x = np.zeros(8)
    x[2], x[4] = -0.2, 0.2  # pitched drone, cup kept upright (alpha = 0)
    assert ch.dynamics(x, [h, h], P)[0] > 0
    # more thrust climbs: vd' < 0 (d points down)
    assert ch.dynamics(np.zeros(8), [h + 1, h + 1], P)[1] < 0
    # the cup sits above the drone: p_cup = p_drone - l (sin a, cos a)
    np.testing.assert_allclose(ch.cup_position(np.zeros(8), P), [0.0, -P.l])
    # a cup tilted north (alpha < 0 puts it at +n) falls further north: alpha'' < 0
    x = np.zeros(8)
    x[4] = -0.1
    assert ch.cup_position(x, P)[0] > 0
    assert ch.dynamics(x, [h, h], P)[5] < 0


def test_drag_acts_on_the_air_relative_velocity():
    p = P.replace(CD=0.7)
    x = X.copy()
    x2 = X.copy()
    x2[:, :2] -= W
    f1, f2 = ch.dynamics(x, U, p, W), ch.dynamics(x2, U, p)
    np.testing.assert_allclose(f1[:, :6], f2[:, :6], atol=1e-12)


_fd = central_difference_jacobian


@pytest.mark.parametrize("p", PARAMS)
def test_continuous_jacobians_match_finite_differences(p):
    """Central differences, h = 1e-6: truncation ~h^2 |f'''| ~ 1e-10, rounding ~1e-16/h ~ 1e-10."""
    fx, fu = ch.continuous_jacobians(X, U, p, W)
    np.testing.assert_allclose(fx, _fd(lambda x: ch.dynamics(x, U, p, W), X), atol=1e-6)
    np.testing.assert_allclose(fu, _fd(lambda u: ch.dynamics(X, u, p, W), U), atol=1e-6)
    Fx, Fu = ch.rod_force_jacobians(X, U, p, W)
    np.testing.assert_allclose(Fx, _fd(lambda x: ch.rod_force(x, U, p, W), X), atol=1e-6)
    np.testing.assert_allclose(Fu, _fd(lambda u: ch.rod_force(X, u, p, W), U), atol=1e-6)


@pytest.mark.parametrize("method", ["euler", "rk4"])
def test_discrete_jacobians_match_finite_differences(method):
    A, B = ch.jacobians(X, U, P, method, W)
    np.testing.assert_allclose(A, _fd(lambda x: ch.discrete_step(x, U, P, method, W), X), atol=1e-7)
    np.testing.assert_allclose(B, _fd(lambda u: ch.discrete_step(X, u, P, method, W), U), atol=1e-7)
    with pytest.raises(ValueError, match="unknown integrator"):
        ch.jacobians(X, U, P, "midpoint")


def test_euler_step_and_rollout():
    x1 = ch.discrete_step(X[0], U[0], P)
    np.testing.assert_allclose(x1, X[0] + P.dt * ch.dynamics(X[0], U[0], P))
    xs = ch.rollout(X[0], U[:3], P, "rk4")
    np.testing.assert_allclose(xs[2], ch.discrete_step(xs[1], U[1], P, "rk4"))


def test_model_plant_step_applies_the_mismatch():
    mm = Mismatch(mass=1.2, inertia=0.8, arm=1.1, cup_mass=0.9, wind_n=-1.0, wind_d=0.5)
    pp = P.replace(md=1.2, J=0.8, ld=1.1, mc=0.9)
    np.testing.assert_allclose(ch.model_plant_step(X[0], U[0], P, mm),
                               ch.discrete_step(X[0], U[0], pp, wind=(-1.0, 0.5)))
