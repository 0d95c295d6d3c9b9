"""The closed loop: hover, disturbance, clipping, delay, noise, failures, trajectory files."""

import numpy as np
import pytest

import quadsim
from quadsim.sim import ControllerError, SimulationError


@pytest.fixture(scope="module")
def hover():
    return quadsim.scenario("hover")


def test_hover_stays_within_1e_6_m_for_10_s(hover):
    traj = quadsim.simulate(hover, plant="mujoco")
    assert traj.steps == 1000 and traj.ok
    assert np.max(np.linalg.norm(traj.states[:, [0, 2]], axis=1)) <= 1e-6
    assert hover.evaluate(traj)["passed"]


def test_same_seed_same_kicks_on_both_plants(hover):
    a = quadsim.simulate(hover, plant="mujoco", disturbance=True, seed=7, duration=3.0)
    b = quadsim.simulate(hover, plant="model", disturbance=True, seed=7, duration=3.0)
    c = quadsim.simulate(hover, plant="model", disturbance=True, seed=8, duration=3.0)
    np.testing.assert_array_equal(a.kick_steps, [0, 100, 200])
    np.testing.assert_array_equal(a.kick_values, b.kick_values)
    assert not np.array_equal(a.kick_values, c.kick_values)
    assert np.all(np.abs(a.kick_values) <= 1.0)
    # the first kick lands on the state after step 0 (course simulator convention)
    np.testing.assert_allclose(a.states[1, [1, 3, 5]], a.kick_values[0], atol=1e-12)
    assert a.kick_indices == (1, 3, 5)


class Const:
    def __init__(self, u):
        self.u = np.asarray(u, float)

    def __call__(self, z, i):
        return self.u


def test_commands_outside_the_range_are_clipped_and_counted(hover):
    traj = quadsim.simulate(hover, controller=Const([12.0, -1.0]), plant="model", duration=0.1)
    assert traj.clipped.sum() == 20
    np.testing.assert_array_equal(traj.applied, np.tile([10.0, 0.0], (10, 1)))
    np.testing.assert_array_equal(traj.controls, np.tile([12.0, -1.0], (10, 1)))
    assert traj.summary()["saturated_commands"] == 20
    assert traj.summary()["thrust_violation_N"] == pytest.approx(2.0)


def test_delay_holds_commands_back(hover):
    class Ramp:
        def __call__(self, z, i):
            return np.array([1.0 + i, 1.0 + i])

    traj = quadsim.simulate(hover, controller=Ramp(), plant="model", mismatch={"delay": 2}, duration=0.05)
    np.testing.assert_array_equal(traj.applied[:, 0], [1, 1, 1, 2, 3])


def test_measurement_noise_reaches_the_controller_only(hover):
    traj = quadsim.simulate(hover, plant="mujoco", mismatch=["noise=0.01"], seed=3, duration=0.5)
    assert np.max(np.abs(traj.states)) < 1e-9  # open loop: noise does not move the drone
    assert 0.005 < np.std(traj.measured) < 0.02
    again = quadsim.simulate(hover, plant="mujoco", mismatch=["noise=0.01"], seed=3, duration=0.5)
    np.testing.assert_array_equal(traj.measured, again.measured)
    assert traj.mismatch["noise"] == 0.01 and "noise=0.01" in traj.meta["mismatch_str"]


@pytest.mark.parametrize("bad, match", [
    (np.array([1.0, 2.0, 3.0]), r"shape \(3,\) at step 5"),
    (np.array([np.nan, 1.0]), r"non-finite thrust at step 5: \[nan, 1.0\]"),
    (np.array([np.inf, 1.0]), r"non-finite thrust at step 5: \[inf, 1.0\]"),
    ("abc", r"step 5"),
])
def test_bad_controller_output_stops_the_run_keeping_what_was_done(hover, tmp_path, bad, match):
    class Breaks:
        def __call__(self, z, i):
            return bad if i == 5 else np.array([2.943, 2.943])

    rrd = tmp_path / "fail.rrd"
    with pytest.raises(ControllerError, match=match) as info:
        quadsim.simulate(hover, controller=Breaks(), record=rrd)
    traj = info.value.trajectory
    assert traj.status == "failed" and traj.failed_step == 5
    assert traj.steps == 5 and len(traj.states) == 6 and np.all(np.isfinite(traj.states))
    traj.save(tmp_path / "fail.npz")
    assert quadsim.Trajectory.load(tmp_path / "fail.npz").failed_step == 5
    from rerun.chunk import RrdReader

    store = RrdReader(rrd).stream().filter(content="/states/x").collect()
    rows = sum(c.num_rows for c in store.stream().to_chunks() if not c.is_static)
    assert rows == 6  # the five steps and the state reached


def test_exception_inside_controller_is_wrapped_with_the_trajectory(hover):
    class Raises:
        def __call__(self, z, i):
            if i == 3:
                raise RuntimeError("solver exploded")
            return np.array([2.943, 2.943])

    with pytest.raises(SimulationError, match="RuntimeError at step 3: solver exploded") as info:
        quadsim.simulate(hover, controller=Raises())
    assert info.value.trajectory.steps == 3


def test_trajectory_npz_roundtrip_is_lossless(hover, tmp_path):
    class Info:
        info = {}

        def __call__(self, z, i):
            self.info = {"solve_time": 1e-3 * i, "iterations": 2}
            return np.array([3.0, 2.9])

    traj = quadsim.simulate(hover, controller=Info(), disturbance=True, seed=2, duration=1.5,
                            mismatch={"mass": 1.1, "delay": 1})
    path = traj.save(tmp_path / "t.npz")
    back = quadsim.Trajectory.load(path)
    for name in ("times", "states", "measured", "controls", "applied", "clipped", "reference",
                 "kick_steps", "kick_values"):
        np.testing.assert_array_equal(getattr(back, name), getattr(traj, name))
    assert back.solver.keys() == {"solve_time", "iterations"}
    np.testing.assert_array_equal(back.solver["solve_time"], traj.solver["solve_time"])
    assert back.mismatch == traj.mismatch and back.params == traj.params
    assert back.kick_indices == traj.kick_indices and back.seed == 2 and back.disturbance


def test_unknown_scenario_lists_the_valid_names():
    with pytest.raises(quadsim.UnknownScenario, match="valid: .*hover"):
        quadsim.scenario("no_such_task")


@pytest.mark.parametrize("spec, match", [
    ({"mass": 0}, "mass"), ({"delay": 1.5}, "delay"), ({"weight": 2}, "unknown mismatch"),
    (["mass"], "key=value"), (["motor_lag=-1"], "motor_lag"),
])
def test_bad_mismatch_is_rejected(spec, match):
    with pytest.raises(ValueError, match=match):
        quadsim.Mismatch.coerce(spec)


def test_kick_bound_study_visits_every_kick_of_each_seed():
    """The per-kick study helper calls the bound at each kick step with that seed's kick."""
    from quadsim.disturbance import CourseDisturbance, kick_bound_study

    p = quadsim.get_params("ilqr2022")
    calls = []

    def bound(k, kick):
        calls.append((k, np.array(kick)))
        return float(k), float(np.max(np.abs(kick)))

    lines = []
    rows = kick_bound_study(p, [3, 4], bound, mass=0.8, log=lines.append)
    assert [r["seed"] for r in rows] == [3, 4] and all(r["mass"] == 0.8 for r in rows)
    assert [k for k, _ in calls] == list(range(0, 1000, 100)) * 2
    d = CourseDisturbance(p.dt, 1000, (1, 3, 5), seed=4)
    np.testing.assert_array_equal(rows[1]["hold_m"], [np.max(np.abs(d.kick(k))) for k in range(0, 1000, 100)])
    assert rows[0]["reach_m"] == [float(k) for k in range(0, 1000, 100)]
    assert len(lines) == 2 and lines[1].startswith("mass x0.8 seed 4: worst kick")
