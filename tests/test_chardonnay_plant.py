"""The Chardonnay's MuJoCo plant against the analytic model: signs, drag, wind, mismatch, sensors."""

import mujoco
import numpy as np
import pytest

from quadsim import chardonnay as ch
from quadsim.integrators import rk4
from quadsim.mismatch import Mismatch
from quadsim.params import get_params
from quadsim.plant import MujocoPlant

P = get_params("chardonnay2021")
RNG = np.random.default_rng(3)
X0 = np.array([0.4, -0.3, -0.25, 0.6, 0.3, -0.8, 1.0, -0.5])


def fine_rk4(x, u, p, wind=(0.0, 0.0), h=0.001, n=20):
    """The analytic model integrated like the plant: RK4 at the physics step, thrust held."""
    step = rk4(lambda z, v, q: ch.dynamics(z, v, q, wind), h)
    for _ in range(n):
        x = step(x, u, p)
    return x


def test_compiled_model_equals_the_dataclass():
    pl = MujocoPlant(P)
    m = pl.model
    assert m.body("drone").mass[0] == P.md and m.body("rod").mass[0] == P.mc
    np.testing.assert_array_equal(m.body("rod").ipos, [0, 0, P.l])
    np.testing.assert_array_equal(m.site("thrust1").pos, [-P.ld, 0, 0])
    np.testing.assert_array_equal(m.site("thrust2").pos, [P.ld, 0, 0])
    np.testing.assert_array_equal(m.dof_damping, [P.CD, P.CD, 0, 0])
    np.testing.assert_array_equal(m.actuator_ctrlrange, [[0, 80]] * 2)
    assert m.opt.gravity[2] == -P.g
    assert m.key("hover").ctrl[0] == ch.hover_thrust(P)


def test_hover_keyframe_holds_still():
    pl = MujocoPlant(P)
    pl.reset(np.zeros(8))
    for _ in range(50):
        x = pl.step(ch.hover_control(P))
    np.testing.assert_allclose(x, 0.0, atol=1e-9)


def test_signs_and_geometry_in_mujoco():
    pl = MujocoPlant(P)
    h = ch.hover_thrust(P)
    pl.reset(np.zeros(8))
    x = pl.step([h - 1, h + 1])
    assert x[3] > 0  # T2 > T1 pitches up: J theta'' = (T2 - T1) ld
    pl.reset([0, 0, -0.2, 0, 0.2, 0, 0, 0])
    x = pl.step([h, h])
    assert x[0] > 0  # theta < 0 accelerates north
    pl.reset(np.zeros(8))
    x = pl.step([h + 2, h + 2])
    assert x[1] < 0 and x[7] < 0  # more thrust climbs (d points down)
    # the cup site sits at p_drone - l (sin a, cos a) in (n, d) = (x, -z)
    pl.reset(X0)
    cup = pl.data.site("cup").xpos
    np.testing.assert_allclose([cup[0], -cup[2]], ch.cup_position(X0, P), atol=1e-12)


@pytest.mark.parametrize("mm", [Mismatch(), Mismatch(mass=1.2, inertia=0.8, arm=1.1, cup_mass=0.9),
                                Mismatch(wind_n=-1.0, wind_d=0.4)])
@pytest.mark.parametrize("cd", [0.01, 1.0])
def test_one_control_period_equals_the_analytic_model(mm, cd):
    """RK4 at 1 ms on both sides; the residual is MuJoCo's 1e-8 kg m^2 cup inertia (~1e-7)."""
    p = P.replace(CD=cd)
    pl = MujocoPlant(p, mm)
    pp = ch.plant_params(p, mm)
    for _ in range(4):
        x0 = X0 + RNG.normal(scale=0.2, size=8)
        u = RNG.uniform(5, 30, size=2)
        pl.reset(x0)
        x = pl.step(u)
        ref = fine_rk4(x0, u, pp, (mm.wind_n, mm.wind_d))
        np.testing.assert_allclose(x, ref, atol=1e-6)
        # and the analytic RK4 step at dt = 0.02 is within its own truncation error
        np.testing.assert_allclose(x, ch.model_plant_step(x0, u, p, mm, method="rk4"), atol=1e-5)


def test_open_loop_flight_tracks_the_model():
    """Two seconds of a varying thrust profile: plant and model stay within 1e-5."""
    pl = MujocoPlant(P)
    t = np.arange(100) * P.dt
    us = np.stack([10 + 3 * np.sin(3 * t), 10 + 3 * np.cos(2 * t)], -1)
    x = pl.reset(np.zeros(8))
    xm = np.zeros(8)
    for u in us:
        x = pl.step(u)
        xm = fine_rk4(xm, u, P)
    assert np.abs(xm).max() > 0.3  # it really flew
    np.testing.assert_allclose(x, xm, atol=1e-5)


def test_thrust_gain_and_motor_lag_reach_the_actuators():
    pl = MujocoPlant(P, Mismatch(thrust_gain=0.9, motor_lag=0.03))
    np.testing.assert_allclose(pl.model.actuator_gear[:, 2], 0.9)
    assert pl.model.actuator_dyntype[0] == mujoco.mjtDyn.mjDYN_FILTER
    pl = MujocoPlant(P, Mismatch(thrust_gain=0.9))
    pl.reset(np.zeros(8))
    x = pl.step([12.0, 12.0])
    np.testing.assert_allclose(x, fine_rk4(np.zeros(8), [10.8, 10.8], P), atol=1e-6)


def test_cup_accelerometer_reads_minus_rod_force_over_cup_mass():
    """MuJoCo's accelerometer is the specific force, along the rod: (0, 0, -F/mc) in the cup frame."""
    mm = Mismatch(cup_mass=1.1)
    pl = MujocoPlant(P, mm, substeps_log=True)
    pl.reset(X0)
    u = np.array([14.0, 9.0])
    pl.step(u)
    row = pl.fine_log[1]
    x, acc = row[1:9], row[9:12]
    F = ch.rod_force(x, u, ch.plant_params(P, mm))
    np.testing.assert_allclose(acc, [0.0, 0.0, -F / 1.1], atol=1e-5)


def test_kicks_land_on_the_named_state_components():
    pl = MujocoPlant(P)
    pl.reset(X0)
    pl.add_to_state(ch.KICK_INDICES, [0.5, -0.25, 1.0])
    np.testing.assert_allclose(pl.state(), X0 + np.array([0.5, -0.25, 0, 1.0, 0, 0, 0, 0]))
    for i in range(8):
        pl.reset(X0)
        pl.add_to_state([i], [0.125])
        e = np.zeros(8)
        e[i] = 0.125
        np.testing.assert_allclose(pl.state(), X0 + e)
