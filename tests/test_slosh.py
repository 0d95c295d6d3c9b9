"""The MJCF slosh body (issue 6 stretch): its pendulum, the unchanged default plant, the one-way estimate."""

import mujoco
import numpy as np
import pytest

from quadsim import chardonnay as ch
from quadsim import spill
from quadsim.chardonnay_plant import SLOSH_SENSOR, ChardonnayMujoco, slosh_body
from quadsim.mismatch import Mismatch
from quadsim.params import get_params
from quadsim.plant import MujocoPlant
from quadsim.trajectory import Trajectory

P = get_params("chardonnay2021")
ZETA = 0.05


def as_traj(pl, mm):
    """A minimal Trajectory around a plant's physics-step log (what the spill measures read)."""
    fine = np.asarray(pl.fine_log)
    return Trajectory(scenario="chardonnay", plant="mujoco", dt=P.dt, times=fine[::20, 0],
                      states=fine[::20, 1:9], measured=fine[:-1:20, 1:9], controls=np.zeros((0, 2)),
                      applied=np.zeros((0, 2)), clipped=np.zeros((0, 2), bool), fine=fine,
                      params=P.as_dict(), kind="chardonnay", mismatch=Mismatch.coerce(mm).as_dict())


def test_slosh_body_is_the_mode_of_the_cup():
    sb = slosh_body(P.l, P.mc, P.g, ZETA)
    assert sb.omega == pytest.approx(spill.slosh_frequency(2 / 3, 1.3, 10.0), rel=1e-12)
    assert sb.omega == pytest.approx(6.9, abs=0.05) and sb.fraction == pytest.approx(0.13, abs=0.005)
    assert sb.length == pytest.approx(P.g / sb.omega**2)
    assert sb.pivot == pytest.approx(P.l + 0.65 * P.l)
    assert sb.damping == pytest.approx(2 * ZETA * sb.mass * sb.length**2 * sb.omega)
    # the cup's mass and centre of mass are the course's
    assert sb.mass + sb.fixed_mass == pytest.approx(P.mc, rel=1e-14)
    com = (sb.fixed_mass * sb.fixed_z + sb.mass * (sb.pivot - sb.length)) / P.mc
    assert com == pytest.approx(P.l, rel=1e-14)


def test_free_oscillation_frequency_and_damping_with_the_cup_held_still():
    """Drone and rod held (their joints removed): the hinge rings at omega sqrt(1 - zeta^2), decays at zeta."""
    spec = ChardonnayMujoco().build(P, Mismatch(slosh_zeta=ZETA), 0.001)
    for name in ("rn", "rd", "theta", "gamma"):
        spec.delete(spec.joint(name))
    key = spec.key("hover")
    key.qpos, key.qvel = [0.0], [0.0]
    m = spec.compile()
    d = mujoco.MjData(m)
    d.qpos[0] = 0.01  # small amplitude: the pendulum's own amplitude correction is ~1e-5
    n = 6000
    phi = np.empty(n)
    for k in range(n):
        phi[k] = d.qpos[0]
        mujoco.mj_step(m, d)
    t = np.arange(n) * m.opt.timestep
    # upward zero crossings (interpolated) -> damped period
    i = np.nonzero((phi[:-1] < 0) & (phi[1:] >= 0))[0]
    tc = t[i] - phi[i] * (t[i + 1] - t[i]) / (phi[i + 1] - phi[i])
    wd = 2 * np.pi / np.mean(np.diff(tc))
    om = spill.slosh_frequency(2 / 3 * P.l, 1.3 * P.l, P.g)
    assert wd == pytest.approx(om * np.sqrt(1 - ZETA**2), rel=2e-3)
    # logarithmic decrement over the peaks
    pk = np.nonzero((phi[1:-1] > phi[:-2]) & (phi[1:-1] >= phi[2:]) & (phi[1:-1] > 0))[0] + 1
    delta = np.log(phi[pk[0]] / phi[pk[-1]]) / (len(pk) - 1)
    zeta = delta / np.sqrt(4 * np.pi**2 + delta**2)
    assert len(pk) >= 5 and zeta == pytest.approx(ZETA, rel=0.02)


def test_hover_is_still_an_equilibrium_with_the_slosh_body():
    mm = Mismatch(slosh_zeta=ZETA)
    pl = MujocoPlant(P, mm, substeps_log=True)
    m = pl.model
    assert m.nq == 5 and m.nsensordata == 10 and m.key("hover").qpos.shape == (5,)
    assert mujoco.mj_getTotalmass(m) == pytest.approx(P.md + P.mc, rel=1e-14)
    assert m.key("hover").ctrl[0] == ch.hover_thrust(P)
    assert m.sensor("slosh_angle").adr[0] == SLOSH_SENSOR
    x = pl.reset(np.zeros(8))
    for _ in range(50):
        x = pl.step(ch.hover_control(P))
    np.testing.assert_allclose(x, 0.0, atol=1e-9)
    # the existing sensors keep their place: the cup accelerometer reads +g along the cup axis
    np.testing.assert_allclose(pl.data.sensordata[:3], [0, 0, P.g], atol=1e-9)
    assert abs(pl.data.qpos[4]) < 1e-9
    res = spill.slosh_kept(as_traj(pl, mm))
    assert res.kept == 1.0 and np.isnan(res.empty_time)


def test_set_state_keeps_the_course_interface_and_rests_the_slosh_hinge():
    pl = MujocoPlant(P, Mismatch(slosh_zeta=ZETA))
    x0 = np.array([0.4, -0.3, -0.25, 0.6, 0.3, -0.8, 1.0, -0.5])
    pl.data.qpos[4], pl.data.qvel[4] = 0.3, 1.0
    np.testing.assert_array_equal(pl.reset(x0), x0)
    assert pl.data.qpos[4] == 0.0 and pl.data.qvel[4] == 0.0


def test_disabled_slosh_leaves_the_plant_unchanged():
    """Default plant: 4 dofs, 9 sensor values, and the trajectory of the model before the slosh body."""
    for mm in (Mismatch(), Mismatch(slosh_zeta=None), Mismatch.coerce(["slosh_zeta=none"])):
        pl = MujocoPlant(P, mm)
        assert pl.model.nq == 4 and pl.model.nsensordata == 9 and pl.system.slosh is None
        pl.reset([0.4, -0.3, -0.25, 0.6, 0.3, -0.8, 1.0, -0.5])
        h = ch.hover_thrust(P)
        for i in range(10):
            x = pl.step([h - 1 + 0.1 * i, h + 1.5 - 0.05 * i])
        # the same run on the plant as committed before the slosh body (0688f72), to the bit there
        ref = [1.2510492880908621, -0.3884370733560373, -0.08855000000000039, 0.9649999999999975,
               0.20345665568333324, -0.17675124613435794, 1.173673714195866, -0.5657224803213586]
        np.testing.assert_allclose(x, ref, rtol=0, atol=1e-12)
    assert "slosh_zeta" not in Mismatch().as_dict() and str(Mismatch()) == "none"


def test_slosh_mismatch_field():
    mm = Mismatch.coerce(["slosh_zeta=0.05", "cup_mass=1.1"])
    assert mm.slosh_zeta == 0.05 and str(mm) == "cup_mass=1.1, slosh_zeta=0.05"
    assert Mismatch.coerce(mm.as_dict()) == mm
    for bad in (-0.1, float("nan"), True):
        with pytest.raises(ValueError, match="slosh_zeta"):
            Mismatch(slosh_zeta=bad)
    with pytest.raises(ValueError, match="slosh_zeta=.*not a number"):
        Mismatch.coerce(["slosh_zeta=wet"])


def test_one_way_estimate_agrees_with_the_two_way_body_on_a_gentle_manoeuvre():
    """Open loop: a slow pitch rock and a climb (|alpha| < 0.17 rad, |phi| < 0.15 rad) for 0.8 s.

    ``slosh_estimate`` driven by this run's logged cup motion integrates the
    same pendulum in the cup frame, so it reproduces MuJoCo's hinge angle
    (to the 1 ms finite-difference of alpha'': measured 1.2e-5 rad).
    """
    mm = Mismatch(slosh_zeta=ZETA)
    pl = MujocoPlant(P, mm, substeps_log=True)
    pl.reset(np.zeros(8))
    h = ch.hover_thrust(P)
    for i in range(40):
        dT = 0.3 * np.sin(2 * np.pi * i * P.dt / 0.8)
        pl.step([h - dT + 0.5, h + dT + 0.5])
    traj = as_traj(pl, mm)
    two = spill.slosh_kept(traj)
    one = spill.slosh_estimate(traj, omega=two.omega, zeta=ZETA)
    assert 0.1 < np.max(np.abs(two.phi)) < 0.2
    np.testing.assert_allclose(one.phi, two.phi, rtol=0, atol=1e-4)
    assert 100 * abs(one.kept - two.kept) < 0.01
    plain = MujocoPlant(P, substeps_log=True)
    plain.reset(np.zeros(8))
    plain.step(ch.hover_control(P))
    with pytest.raises(ValueError, match="slosh body"):
        spill.slosh_kept(as_traj(plain, Mismatch()))


def test_chardonnay_script_slosh_flag(tmp_path):
    import json
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent
    r = subprocess.run([sys.executable, "scripts/chardonnay.py", "--scenario", "chardonnay", "--quick",
                        "--slosh", "0.05", "--no-record", "--out", str(tmp_path)], cwd=root,
                       capture_output=True, text=True, timeout=600,
                       env={"MUJOCO_GL": "egl", "MPLBACKEND": "Agg", "CI": "1", "OMP_NUM_THREADS": "1",
                            "PATH": "/usr/bin:/bin"})
    assert r.returncode == 0, r.stderr
    rep = json.loads((tmp_path / "summary.json").read_text())[0]
    assert rep["mismatch"] == "slosh_zeta=0.05"
    for key in ("slosh_body", "slosh_one_way"):
        assert rep[key]["zeta"] == 0.05 and 0 <= rep[key]["kept_percent"] <= 100
    assert (tmp_path / "chardonnay_slosh0.05.png").stat().st_size > 1000
