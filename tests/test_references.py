"""Flat and naive references: closed forms, the dynamics by finite differences, spline curves."""

import numpy as np
import pytest

from quadsim.params import get_params
from quadsim.planar import dynamics
from quadsim.references import circle, flat_reference, flat_states, naive_reference, spline_curve

P = get_params("ilqr2022")


def test_circle_derivatives_match_finite_differences():
    cur = circle(1.3, 7.0, center=(0.5, -2.0), phase=0.4)
    t = np.linspace(0.0, 7.0, 41)
    h = 1e-4
    d = cur(t)
    for k in range(4):
        fd = (cur(t + h)[k] - cur(t - h)[k]) / (2 * h)
        # central difference error ~ h^2 |d^{k+3}| / 6 with |d^n| = R w^n <= 1.3 * 0.9^n: < 1e-7.
        np.testing.assert_allclose(fd, d[k + 1], atol=1e-6)


def test_flat_state_at_the_circle_start_matches_the_closed_form():
    w = 2 * np.pi / 10.0
    z, u = flat_states(circle(1.0, 10.0)(np.array([0.0])), P)
    # At (1, 0) the acceleration is (-w^2, 0): theta = atan2(w^2, g), thrust m sqrt(w^4 + g^2).
    np.testing.assert_allclose(z[0], [1.0, 0.0, 0.0, w, np.arctan2(w**2, P.gravity), z[0, 5]], atol=1e-12)
    np.testing.assert_allclose(u[0].sum(), P.mass * np.hypot(w**2, P.gravity), rtol=1e-12)
    # Uniform circle: |a| constant, the thrust direction turns with omega = theta'; check by FD below.


def test_flat_states_satisfy_the_continuous_dynamics():
    """d/dt of the flat states (central differences in time) equals dynamics(z, u)."""
    cur = circle(1.0, 10.0)
    t = np.linspace(0.5, 9.5, 37)
    h = 1e-4
    z, u = flat_states(cur(t), P)
    zp, _ = flat_states(cur(t + h), P)
    zm, _ = flat_states(cur(t - h), P)
    fd = (zp - zm) / (2 * h)
    np.testing.assert_allclose(fd, dynamics(z, u, P), atol=1e-7)


def test_flat_states_of_a_spline_through_samples_match_the_exact_curve():
    """A degree-7 spline through 201 samples of the circle reproduces its flat states."""
    cur = circle(1.0, 10.0)
    ts = np.linspace(0.0, 10.0, 201)
    spl = spline_curve(ts, cur(ts)[0])
    t = np.linspace(1.0, 9.0, 17)
    z_exact, u_exact = flat_states(cur(t), P)
    z_spl, u_spl = flat_states(spl(t), P)
    np.testing.assert_allclose(z_spl, z_exact, atol=1e-6)
    np.testing.assert_allclose(u_spl, u_exact, atol=1e-5)


def test_flat_states_of_a_general_curve_satisfy_the_dynamics():
    """A lemniscate-like spline with large accelerations: still dynamically consistent."""
    ts = np.linspace(0.0, 6.0, 121)
    xy = np.stack([2 * np.sin(ts), np.sin(2 * ts)], axis=1)
    spl = spline_curve(ts, xy)
    t = np.linspace(0.5, 5.5, 21)
    h = 1e-4
    z, u = flat_states(spl(t), P)
    fd = (flat_states(spl(t + h), P)[0] - flat_states(spl(t - h), P)[0]) / (2 * h)
    np.testing.assert_allclose(fd, dynamics(z, u, P), atol=1e-5)


def test_flat_reference_shapes_and_naive_reference():
    ref = flat_reference(circle(), P, 1000)
    assert ref.states.shape == (1001, 6) and ref.controls.shape == (1001, 2) and ref.steps == 1000
    assert np.max(np.abs(ref.states[:, 4])) == pytest.approx(np.arctan2((2 * np.pi / 10) ** 2, P.gravity), abs=1e-3)
    nv = naive_reference(circle(), P, 1000, theta=np.pi / 4)
    np.testing.assert_allclose(nv.states[:, [0, 1, 2, 3]], ref.states[:, [0, 1, 2, 3]], atol=1e-15)
    assert np.all(nv.states[:, 4] == np.pi / 4) and np.all(nv.states[:, 5] == 0)
    np.testing.assert_allclose(nv.controls, P.mass * P.gravity / 2)


def test_free_fall_is_rejected_and_low_degree_spline_too():
    d = np.zeros((5, 3, 2))
    d[2, :, 1] = -P.gravity
    with pytest.raises(ValueError, match="free fall"):
        flat_states(d, P)
    with pytest.raises(ValueError, match="k must be >= 5"):
        spline_curve(np.linspace(0, 1, 10), np.zeros((10, 2)), k=3)
