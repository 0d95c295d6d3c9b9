"""The MuJoCo plant: compiled model equals the dataclass, signs, integrator accuracy, mismatch."""

import os

import mujoco
import numpy as np
import pytest

from quadsim import planar
from quadsim.integrators import rk4
from quadsim.mismatch import Mismatch
from quadsim.params import get_params
from quadsim.plant import MujocoPlant, ModelPlant, ModelFileError

P = get_params("ilqr2022")


def full_mass_matrix(m, d):
    """MuJoCo 4 dropped ``d.qM``: ``mj_fullM(model, data, dst)`` (NOTES-mujoco-rerun.md)."""
    dst = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, d, dst)
    return dst


@pytest.mark.parametrize("name", ["ilqr2022", "sqp2024"])
def test_compiled_model_equals_dataclass(name):
    p = get_params(name)
    pl = MujocoPlant(p)
    m, d = pl.model, pl.data
    bid = m.body("quad").id
    assert m.body_mass[bid] == p.mass
    mujoco.mj_forward(m, d)
    dst = full_mass_matrix(m, d)
    assert dst[0, 0] == p.mass and dst[1, 1] == p.mass
    assert dst[2, 2] == p.inertia
    np.testing.assert_array_equal(m.site("thrust1").pos, [p.arm, 0, 0])
    np.testing.assert_array_equal(m.site("thrust2").pos, [-p.arm, 0, 0])
    np.testing.assert_array_equal(m.actuator_ctrlrange, [[p.u_min, p.u_max]] * 2)
    assert m.opt.gravity[2] == -p.gravity
    assert m.key("hover").ctrl[0] == p.mass * p.gravity / 2
    assert m.opt.timestep == 0.001 and m.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4
    assert m.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_CONTACT


def test_signs_match_the_analytic_model():
    """At theta = 0.3, u = (4, 2) MuJoCo's accelerations equal the analytic model's."""
    pl = MujocoPlant(P)
    z = np.array([0.1, 0.2, 0.3, -0.1, 0.3, 0.5])
    pl.reset(z)
    pl.data.ctrl[:] = [4.0, 2.0]
    mujoco.mj_forward(pl.model, pl.data)
    f = planar.dynamics(z, np.array([4.0, 2.0]), P)
    np.testing.assert_allclose(pl.data.qacc, [f[1], f[3], f[5]], atol=1e-12)
    # positive theta tilts thrust towards -x, u1 > u2 spins counter-clockwise
    assert f[1] < 0 and f[5] > 0


def _open_loop(n, seed=0):
    rng = np.random.default_rng(seed)
    h = P.hover_thrust
    return np.clip(h + rng.normal(0, 0.3, size=(n, 2)) + 0.2 * np.sin(np.arange(n) / 30.0)[:, None], 0, 10)


def test_mujoco_matches_exact_integration_of_the_analytic_model():
    """MuJoCo RK4 at 1 ms equals an analytic RK4 at 1 ms to round-off: the plant is the model's ODE."""
    us = _open_loop(200)
    pl = MujocoPlant(P)
    z = pl.reset(np.zeros(6))
    zs = [z]
    for u in us:
        zs.append(pl.step(u))
    fine = rk4(planar.dynamics, 0.001)
    za = np.zeros(6)
    ref = [za]
    for u in us:
        for _ in range(10):
            za = fine(za, u, P)
        ref.append(za)
    # bound: both are the same RK4 scheme; the difference is floating-point order
    np.testing.assert_allclose(np.array(zs), np.array(ref), atol=1e-9)


def test_mujoco_against_the_euler_model_plant():
    """Same open-loop thrusts on both plants over 2 s: the gap is the Euler model's discretization error.

    Explicit Euler at dt = 0.01 s has a local error O(dt^2) a step: over 2 s
    with these thrusts the positions differ by a few millimetres, and halving
    dt roughly halves the gap (first order).  We bound it at 1 cm.
    """
    gap = _largest_position_gap(MujocoPlant(P), ModelPlant(P), _open_loop(200, seed=3))
    assert 1e-5 < gap < 1e-2


def _largest_position_gap(a, b, us) -> float:
    """Largest distance between the positions of two plants driven by the same thrusts from rest."""
    za, zb = a.reset(np.zeros(6)), b.reset(np.zeros(6))
    gap = 0.0
    for u in us:
        za, zb = a.step(u), b.step(u)
        gap = max(gap, np.linalg.norm(za[[0, 2]] - zb[[0, 2]]))
    return gap


def test_halving_the_physics_step_changes_a_10s_run_by_less_than_1e_4_m():
    us = _open_loop(1000, seed=4)
    finals = []
    for dt in (0.001, 0.0005):
        pl = MujocoPlant(P, physics_dt=dt)
        pl.reset(np.zeros(6))
        for u in us:
            z = pl.step(u)
        finals.append(z)
    assert np.linalg.norm(finals[0][[0, 2]] - finals[1][[0, 2]]) < 1e-4


def test_mismatch_changes_the_compiled_plant_not_the_model():
    mm = Mismatch(mass=1.2, inertia=0.9, arm=1.1, thrust_gain=0.95, motor_lag=0.03)
    pl = MujocoPlant(P, mm)
    m = pl.model
    assert m.body_mass[m.body("quad").id] == pytest.approx(P.mass * 1.2)
    mujoco.mj_forward(m, pl.data)
    dst = full_mass_matrix(m, pl.data)
    assert dst[0, 0] == pytest.approx(P.mass * 1.2)  # the mass matrix sees it too (MjSpec, not body_mass)
    assert dst[2, 2] == pytest.approx(P.inertia * 0.9)
    assert m.site("thrust1").pos[0] == pytest.approx(P.arm * 1.1)
    assert m.actuator_gear[0, 2] == pytest.approx(0.95)
    assert m.actuator_dyntype[0] == mujoco.mjtDyn.mjDYN_FILTER and m.actuator_dynprm[0, 0] == 0.03
    assert P.mass == 0.6  # the model's parameters are untouched


def test_heavier_plant_sinks_under_model_hover_thrust_on_both_plants():
    u = planar.hover_control(P)
    for cls in (MujocoPlant, ModelPlant):
        pl = cls(P, Mismatch(mass=1.25))
        pl.reset(np.zeros(6))
        for _ in range(100):
            z = pl.step(u)
        # a = g (1/1.25 - 1) = -1.962 m/s^2 -> about -0.98 m after 1 s
        assert z[2] == pytest.approx(-0.5 * 9.81 * 0.2 * 1.0, rel=0.03), cls.__name__


def test_motor_lag_delays_the_thrust():
    pl = MujocoPlant(P, Mismatch(motor_lag=0.05))
    pl.reset(np.zeros(6))
    pl.step(np.array([2.943, 2.943]))
    pl.step(np.array([6.0, 6.0]))
    # after 10 ms of a 50 ms lag the rotor has moved 1 - exp(-0.2) = 18 % of the way
    f = pl.applied_thrust()
    assert f[0] == pytest.approx(2.943 + (6 - 2.943) * (1 - np.exp(-0.2)), rel=1e-6)


def test_malformed_model_file_names_the_file_and_mujoco_message(tmp_path, monkeypatch):
    from quadsim import assets

    bad = tmp_path / "planar_quadrotor.xml"
    bad.write_text("<mujoco><worldbody><body name='quad'></worldbody></mujoco>")
    monkeypatch.setattr(assets, "MODELS_DIRS", (tmp_path,))
    with pytest.raises(ModelFileError, match=r"planar_quadrotor\.xml.*(XML|Error|error)"):
        MujocoPlant(P)
    bad.unlink()
    with pytest.raises(FileNotFoundError, match="planar_quadrotor.xml"):
        MujocoPlant(P)


def test_control_period_must_be_a_multiple_of_the_physics_step():
    with pytest.raises(ValueError, match="whole multiple"):
        MujocoPlant(P, physics_dt=0.003)


def test_the_plant_integrator_can_be_chosen_and_is_checked():
    """``integrator``: MuJoCo's Euler at 1 ms departs from the RK4 plant by its first-order
    error (small, not zero); an unknown name and the analytic plant are refused."""
    rk, eu = MujocoPlant(P), MujocoPlant(P, integrator="euler")
    assert rk.model.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4
    assert eu.model.opt.integrator == mujoco.mjtIntegrator.mjINT_EULER
    assert 1e-6 < _largest_position_gap(rk, eu, _open_loop(200, seed=3)) < 1e-2
    with pytest.raises(ValueError, match="valid: rk4, euler"):
        MujocoPlant(P, integrator="verlet")
    from quadsim.plant import make_plant

    with pytest.raises(ValueError, match="MuJoCo plant only"):
        make_plant("model", P, integrator="euler")
