"""Spill measures: the course rule (closed forms), its leaking variant, rod force, accelerometer."""

import numpy as np
import pytest

from quadsim import chardonnay as ch
from quadsim import spill
from quadsim.params import get_params
from quadsim.plant import MujocoPlant
from quadsim.trajectory import Trajectory

P = get_params("chardonnay2021")


def fake_traj(times, states, fine=None, applied=None):
    n = len(states) - 1
    applied = np.full((n, 2), ch.hover_thrust(P)) if applied is None else applied
    return Trajectory(scenario="chardonnay", plant="mujoco", dt=P.dt, times=np.asarray(times),
                      states=np.asarray(states), measured=np.asarray(states)[:-1], controls=applied,
                      applied=applied, clipped=np.zeros((n, 2), bool), fine=fine,
                      params=P.as_dict(), kind="chardonnay", mismatch={"cup_mass": 1.0})


def test_rim_level_closed_form():
    assert spill.rim_level(0.0) == pytest.approx(1.3)
    assert spill.rim_level(np.arctan(0.39)) == pytest.approx(1.3 - 0.13)
    assert spill.rim_level(-np.arctan(0.39)) == pytest.approx(1.17)
    assert spill.rim_level(np.pi / 2) == 0.0 and spill.rim_level(-2.0) == 0.0
    assert spill.rim_level(np.arctan(3.9) + 0.01) == 0.0  # brim below the liquid: empty


def test_course_rule_keeps_the_worst_tilt_and_never_recovers():
    t = np.linspace(0, 2, 201)
    alpha = 0.5 * np.sin(np.pi * t) * np.where(t > 1, -1.3, 1.0)
    states = np.zeros((201, 8))
    states[:, 2] = alpha / 2
    states[:, 4] = alpha / 2
    res = spill.spill_course_rule(fake_traj(t, states))
    worst = np.abs(np.tan(alpha)).max()
    assert res.kept == pytest.approx(1 - worst / 3.9, abs=1e-12)
    assert res.max_abs_tan == pytest.approx(worst)
    assert res.worst_time == pytest.approx(1.5)
    assert np.all(np.diff(res.level) <= 0) and not res.fine
    assert spill.kept_percent(fake_traj(t, states)) == pytest.approx(100 * res.kept)


def test_leaking_variant_loses_1_5_percent_per_second():
    t = np.linspace(0, 2, 2001)
    states = np.zeros((2001, 8))
    res = spill.spill_course_rule(fake_traj(t, states), leak=True)
    assert res.kept == pytest.approx(1 - 0.015 * 2, abs=1e-12)
    # leak and tilt: the tilt's cap applies to what is left
    states[1000:, 2] = np.arctan(0.195)  # cap at 95 % of full from t = 1 s
    res = spill.spill_course_rule(fake_traj(t, states), leak=True)
    assert res.kept == pytest.approx(0.95 - 0.015 * 1.0, abs=1e-12)


def test_fine_log_is_preferred_over_control_steps():
    t = np.array([0.0, 0.02])
    states = np.zeros((2, 8))
    fine = np.zeros((21, 1 + 8 + 9))
    fine[:, 0] = np.linspace(0, 0.02, 21)
    fine[10, 1 + 4] = np.arctan(0.39)  # a tilt only seen between control steps
    res = spill.spill_course_rule(fake_traj(t, states, fine))
    assert res.fine and res.kept == pytest.approx(0.9)


def _mujoco_traj(x0, us, mc_factor=1.0):
    from quadsim.mismatch import Mismatch

    pl = MujocoPlant(P, Mismatch(cup_mass=mc_factor), substeps_log=True)
    states = [pl.reset(x0)]
    for u in us:
        states.append(pl.step(u))
    tr = fake_traj(np.arange(len(us) + 1) * P.dt, np.array(states), np.array(pl.fine_log),
                   np.asarray(us, float))
    tr.mismatch["cup_mass"] = mc_factor
    return tr


def test_rod_force_from_the_accelerometer_equals_the_model():
    x0 = np.array([0.4, -0.3, -0.25, 0.6, 0.3, -0.8, 1.0, -0.5])
    us = np.array([[14.0, 9.0], [8.0, 12.0], [10.0, 10.0]])
    tr = _mujoco_traj(x0, us)
    t, F = spill.rod_force_series(tr)
    assert len(t) == 60 and t[0] == pytest.approx(0.001)
    # the physics-step samples ending each control period: thrust u_k at state x_{k+1}
    for k in range(3):
        np.testing.assert_allclose(F[20 * k + 19], ch.rod_force(tr.states[k + 1], us[k], P), atol=1e-5)
    # without a fine log: the model at the control steps
    tr.fine = None
    t2, F2 = spill.rod_force_series(tr)
    np.testing.assert_allclose(F2, ch.rod_force(tr.states[:3], us, P))


def test_physical_measure_hover_is_into_the_cup_and_free_fall_is_out():
    hover = _mujoco_traj(np.zeros(8), [ch.hover_control(P)] * 5)
    ph = spill.physical_spill(hover)
    assert ph.always_into_cup and ph.worst_axial == pytest.approx(P.g, abs=1e-9)
    assert ph.max_angle == pytest.approx(0.0, abs=1e-6)
    assert spill.max_rod_force(hover) == pytest.approx(-P.mc * P.g, abs=1e-8)
    # rotors off and the rod spinning at 6 rad/s: the rod pulls the cup (F > 0),
    # the apparent gravity points out of its mouth all along
    x0 = np.zeros(8)
    x0[5] = 6.0
    spin = _mujoco_traj(x0, [[0.0, 0.0]] * 5)
    ph = spill.physical_spill(spin)
    assert ph.fraction_out == 1.0 and ph.max_angle == pytest.approx(np.pi, abs=1e-6)
    F0 = P.mc * P.md * P.l * 36 / (P.md + P.mc)  # closed form at t = 0: 18 N of tension
    assert ph.axial[0] == pytest.approx(-F0 / P.mc, rel=2e-2)
    assert spill.max_rod_force(spin) == pytest.approx(F0, rel=2e-2)
    # more thrust than hover pulls harder on the cup: still into it, F below -mc g
    push = _mujoco_traj(np.zeros(8), [[15.0, 15.0]] * 5, mc_factor=1.1)
    assert spill.max_rod_force(push) < -1.1 * P.g
    with pytest.raises(ValueError, match="substeps_log"):
        hover.fine = None
        spill.physical_spill(hover)


def test_slosh_mode_constants_and_static_deflection():
    """First mode of the 2l/3 x 1.3l cup: ~6.9 rad/s and ~13 % of the liquid (issue 6)."""
    assert spill.slosh_frequency(2 / 3, 1.3, 10.0) == pytest.approx(6.86, abs=0.01)
    assert spill.slosh_mass_fraction(2 / 3, 1.3) == pytest.approx(0.132, abs=0.001)
    # cup at rest: no slosh; a steady spin-up alpha'' = c: phi -> (h_p - L) c / (g - h_p alpha'^2)
    # (small angle; the Euler force's lever arm is the bob's height h_p - L above the base)
    t = np.arange(0, 8.0 + 1e-9, 0.001)
    fine = np.zeros((len(t), 1 + 8 + 9))
    fine[:, 0] = t
    fine[:, 1 + 8 + 2] = P.g
    rest = spill.slosh_estimate(fake_traj(t[[0, -1]], np.zeros((2, 8)), fine), zeta=0.5)
    assert rest.kept == 1.0 and np.all(rest.phi == 0.0)
    c = 0.05
    fine[:, 1 + 3] = c * t  # theta_dot grows linearly: alpha'' = c
    res = spill.slosh_estimate(fake_traj(t[[0, -1]], np.zeros((2, 8)), fine), zeta=0.5)
    L, hp = P.g / spill.SLOSH_OMEGA**2, 0.5 * spill.CUP_HEIGHT
    assert res.phi[-1] == pytest.approx((hp - L) * c / (P.g - hp * (c * t[-1]) ** 2), rel=1e-3)
    assert res.kept == pytest.approx(1 - abs(np.tan(res.phi).min()) / 3.9, rel=1e-3)
