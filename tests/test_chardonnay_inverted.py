"""The course rule's loophole (README, "Why no controller can keep much more than ~84 %").

The ~84 % ceiling holds for manoeuvres that keep the drone upright.  A drone that turns
upside down can thrust downwards, pull the cup down faster than gravity and keep its
geometric tilt small: under the course rule such a manoeuvre keeps over 90 %.  The
guess below is the MuJoCo flight of one found by ``scripts/chardonnay.py --multistart 3``
(rounded states and thrusts; a warm start, not a result): the NLMPC re-solves it from the
true start and flies it on MuJoCo.  The physical measures show why it is no answer:
the rod is in tension and the apparent gravity points out of the cup.
"""

from pathlib import Path

import numpy as np

import quadsim
from quadsim import spill
from quadsim.scenarios.chardonnay import controller_for

GUESS = Path(__file__).parent / "data" / "chardonnay_inverted_guess.npz"


def test_an_inverted_manoeuvre_beats_the_upright_ceiling_under_the_course_rule_only():
    sc = quadsim.scenario("chardonnay")
    d = np.load(GUESS)
    ctrl = controller_for(sc, cache_first_plan=False)
    ctrl.plan_from_guess(sc.x0, d["states"], d["thrusts"])
    traj = quadsim.simulate(sc, controller=ctrl, plant="mujoco")
    result = sc.evaluate(traj)
    assert result["passed"], [c for c in result["checks"] if not c["passed"]]
    assert spill.kept_percent(traj) > 90.0                 # the upright optimum: ~84 %
    assert np.min(traj.states[:, 2]) < -np.pi / 2          # the drone flies upside down
    assert spill.max_rod_force(traj) > 10.0                # the cup is pulled, not seated
    assert spill.physical_spill(traj).fraction_out > 0.2   # the liquid would leave the cup
