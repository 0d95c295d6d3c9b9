"""``chardonnay_seated`` closed loop on the MuJoCo plant (issue 6 targets), and the NLMPC's
cup-mass estimate and first-plan cache.

The seated targets: at least 82.0 % kept under the course rule, the rod force never
above -1 N at any physics step, the apparent gravity into the cup throughout
(accelerometer), rest at (4, 0) within 5 cm, 5 cm/s and 0.05 rad at t = 2 s,
thrust in [0, 80] N.
"""

import numpy as np
import pytest

import quadsim
from quadsim import spill
from quadsim.scenarios.chardonnay import terminal_errors
from support import nominal_mujoco_run


@pytest.fixture(scope="module")
def seated_run():
    return nominal_mujoco_run("chardonnay_seated")


def test_chardonnay_seated_targets_on_mujoco(seated_run):
    sc, traj, _ = seated_run
    assert traj.fine is not None and len(traj.fine) == 20 * sc.steps + 1  # every physics step
    assert spill.kept_percent(traj) >= 82.0
    assert spill.max_rod_force(traj) <= -1.0
    ps = spill.physical_spill(traj)
    assert ps.fraction_out == 0.0
    err = terminal_errors(traj)
    assert err["rn"] <= 0.05 and err["rd"] <= 0.05
    assert err["speed"] <= 0.05 and err["angle"] <= 0.05
    assert np.all((traj.controls >= 0) & (traj.controls <= 80)) and not traj.clipped.any()
    assert sc.evaluate(traj)["passed"]


def test_cup_mass_estimate_finds_the_plants_cup(seated_run):
    """The controller's model keeps the nominal cup on the nominal plant; on a plant whose cup
    is 10 % heavier its model has the plant's cup after a few steps; a second controller of the
    same scenario reuses the first plan (``chardonnay``: its re-solves are the cheaper ones)."""
    sc, nominal, ctrl = seated_run
    assert ctrl.p.mc == pytest.approx(sc.params.mc, rel=1e-4)
    sc = quadsim.scenario("chardonnay")
    first = quadsim.simulate(sc, controller=sc.controller(), plant="mujoco", duration=0.02)
    ctrl2 = sc.controller()
    traj = quadsim.simulate(sc, controller=ctrl2, plant="mujoco", mismatch={"cup_mass": 1.1}, duration=0.1)
    assert traj.solver["first_plan_cached"][0] == 1.0
    np.testing.assert_allclose(traj.controls[0], first.controls[0], atol=1e-12)  # the same first plan
    assert ctrl2.p.mc == pytest.approx(1.1 * sc.params.mc, rel=1e-4)
    assert ctrl2.mass_estimates[0] == pytest.approx(1.1 * sc.params.mc, rel=1e-3)  # from one transition


def test_both_scenarios_on_plants_integrated_like_a_default_mjcf():
    """An outside MJCF would likely use MuJoCo's Euler or implicitfast integrator, not RK4:
    the controller's model (RK4 at 20 ms) then mismatches the plant by the plant's own
    integration error.  Measured (docs/chardonnay.md): `chardonnay` meets every criterion but
    the kept one, 83.88-83.97 % (the upright optimum leaves 0.04 points of margin);
    `chardonnay_seated` keeps 82.07-82.09 % and meets every criterion.  Before the soft
    terminal condition from 20 steps out (it was 10), implicitfast at 2 ms ended 8 cm and
    0.37 m/s off the target in a fresh process (not in every process: ProxSuite's run-to-run
    differences decide it)."""
    plain = quadsim.scenario("chardonnay")
    traj = quadsim.simulate(plain, plant="mujoco", physics_integrator="implicitfast", physics_dt=0.002)
    failed = [c for c in plain.evaluate(traj)["checks"] if not c["passed"]]
    assert all(c["name"].startswith("drink kept") for c in failed), failed
    assert spill.kept_percent(traj) > 83.8
    assert traj.meta["physics_integrator"] == "implicitfast"
    seated = quadsim.scenario("chardonnay_seated")
    traj = quadsim.simulate(seated, plant="mujoco", physics_integrator="euler")
    result = seated.evaluate(traj)
    assert result["passed"], [c for c in result["checks"] if not c["passed"]]
