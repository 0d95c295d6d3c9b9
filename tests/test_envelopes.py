"""Every scenario meets its success criteria on the MuJoCo plant at every corner of its mismatch envelope.

Each scenario declares (``Scenario.envelope``) the plant deviations its
controller is built to survive and (``Scenario.criteria`` /
``disturbance_criteria``) what success means.  Here each declared corner runs
once on MuJoCo with a fixed seed; the course disturbance is on where the
scenario says its envelope includes it.  The wide sweeps live in
``quadsim sweep`` and ``scripts/``.
"""

import numpy as np
import pytest

import quadsim

SEED = 11


# Declared corners whose targets are not met yet: strict xfails, so they stay
# visible in every run and turn into a failure the day they pass (then delete
# the entry).  Each names the issue that carries the evidence.
KNOWN_UNMET: dict = {}


def _cases():
    cases = []
    for name in quadsim.scenario_names():
        sc = quadsim.scenario(name)
        for corner in sc.envelope:
            label = ",".join(f"{k}={v:g}" for k, v in corner.items()) or "nominal"
            reason = KNOWN_UNMET.get((name, tuple(sorted(corner.items()))))
            marks = [pytest.mark.xfail(strict=True, reason=reason)] if reason else []
            cases.append(pytest.param(name, corner, sc.envelope_disturbance, id=f"{name}[{label}]",
                                      marks=marks))
    return cases


_SCENARIOS = {}


def _scenario(name):
    if name not in _SCENARIOS:
        _SCENARIOS[name] = quadsim.scenario(name)
    return _SCENARIOS[name]


@pytest.mark.slow
@pytest.mark.parametrize("name, corner, disturbance", _cases())
def test_scenario_meets_its_envelope_corner(name, corner, disturbance):
    sc = _scenario(name)
    traj = quadsim.simulate(sc, plant="mujoco", disturbance=disturbance, mismatch=corner, seed=SEED)
    result = sc.evaluate(traj)
    failed = [c for c in result["checks"] if not c["passed"]]
    assert result["passed"], f"{name} with {corner}: status {traj.status} {traj.error}; failed {failed}"


# the envelopes issue 7 sets; the other scenarios may declare theirs
REQUIRED_ENVELOPES = ("lqr_hover", "tvlqr_circle", "ilqr_flip", "mpc_loop", "chardonnay")


def test_every_scenario_declares_criteria_and_the_required_envelopes():
    for name in quadsim.scenario_names():
        sc = _scenario(name)
        assert sc.criteria, f"{name} declares no success criteria"
        if name in REQUIRED_ENVELOPES:
            assert sc.envelope, f"{name} declares no mismatch envelope"
        for corner in sc.envelope:
            quadsim.Mismatch.coerce(corner)  # every corner is a valid mismatch


def test_nominal_run_of_every_scenario_passes_its_criteria():
    """Without mismatch or disturbance every scenario passes (the baseline of each envelope)."""
    failures = []
    for name in quadsim.scenario_names():
        sc = _scenario(name)
        traj = quadsim.simulate(sc, plant="mujoco")
        res = sc.evaluate(traj, disturbance=False)
        if not res["passed"]:
            failures.append((name, [c for c in res["checks"] if not c["passed"]]))
        assert np.all(np.isfinite(traj.controls))
        assert np.all((traj.controls >= sc.params.u_min - 1e-9) & (traj.controls <= sc.params.u_max + 1e-9)), \
            f"{name}: controller returned thrusts outside [u_min, u_max]"
    assert not failures, failures
