"""Infinite-horizon LQR: against scipy and the scalar closed form; the hover regulator in closed loop."""

import numpy as np
import pytest
import scipy.linalg as sl

import quadsim
from controllers.lqr import (allocate_attitude_priority, allocate_weighted, dlqr, hover_lqr,
                             lqr_control)
from controllers.riccati import box_qp
from quadsim.params import get_params
from quadsim.planar import hover_control, jacobians

P = get_params("ilqr2022")


def _hover_AB():
    return jacobians(np.zeros(6), hover_control(P), P)


def test_dlqr_matches_scipy_on_the_hover_model():
    A, B = _hover_AB()
    Q, R = np.diag([10, 1, 10, 1, 10, 1.0]), 0.1 * np.eye(2)
    g = dlqr(A, B, Q, R)
    Ps = sl.solve_discrete_are(A, B, Q, R)
    Ks = -np.linalg.solve(R + B.T @ Ps @ B, B.T @ Ps @ A)
    # Riccati iteration stopped at a relative change of 1e-11 per step; the
    # slowest closed-loop pole (|lambda| ~ 0.98) leaves ~1e-9 relative error.
    np.testing.assert_allclose(g.P, Ps, rtol=1e-7, atol=1e-7 * np.abs(Ps).max())
    np.testing.assert_allclose(g.K, Ks, rtol=1e-7, atol=1e-8)
    assert g.spectral_radius < 1


def test_dlqr_matches_scipy_with_cross_terms_on_random_systems():
    rng = np.random.default_rng(3)
    for _ in range(5):
        A = rng.normal(size=(4, 4)) * 0.6
        B = rng.normal(size=(4, 2))
        M = rng.normal(size=(4, 4))
        Q = M @ M.T + np.eye(4)
        R = np.diag(rng.uniform(0.5, 2, 2))
        S = 0.1 * rng.normal(size=(2, 4))
        g = dlqr(A, B, Q, R, S=S)
        # our cost 1/2 (z'Qz + u'Ru) + u'Sz is scipy's x'Qx + u'Ru + 2 x's u with s = S'.
        Ps = sl.solve_discrete_are(A, B, Q, R, s=S.T)
        np.testing.assert_allclose(g.P, Ps, rtol=1e-7, atol=1e-8)


def test_dlqr_matches_the_scalar_closed_form():
    a, b, q, r = 1.05, 0.3, 2.0, 0.5
    # P = q + a^2 P - a^2 b^2 P^2 / (r + b^2 P)  <=>  b^2 P^2 + (r(1 - a^2) - q b^2) P - q r = 0
    c1 = r * (1 - a**2) - q * b**2
    Pc = (-c1 + np.sqrt(c1**2 + 4 * b**2 * q * r)) / (2 * b**2)
    Kc = -a * b * Pc / (r + b**2 * Pc)
    g = dlqr([[a]], [[b]], [[q]], [[r]])
    assert g.P[0, 0] == pytest.approx(Pc, rel=1e-9)
    assert g.K[0, 0] == pytest.approx(Kc, rel=1e-9)


def test_dlqr_rejects_bad_input():
    A, B = _hover_AB()
    with pytest.raises(ValueError, match="positive definite"):
        dlqr(A, B, np.eye(6), np.zeros((2, 2)))
    with pytest.raises(ValueError, match="shapes"):
        dlqr(A, B, np.eye(5), np.eye(2))
    with pytest.raises(RuntimeError, match="did not converge|diverged"):
        dlqr([[2.0]], [[0.0]], [[1.0]], [[1.0]], max_iter=1000)  # unstabilizable


def test_weighted_allocation_is_the_box_qp_solution():
    rng = np.random.default_rng(0)
    T, tau = rng.uniform(-10, 40, 300), rng.uniform(-6, 6, 300)
    M = np.array([[0.5, 0.5], [0.5, -0.5]])       # (s, d) = M u
    for rho in (0.3, 1.0, 4.0, 1e3):
        U = allocate_weighted(T, tau, P, rho)
        W = np.diag([1.0, rho])
        for j in range(len(T)):
            target = np.array([T[j] / 2, tau[j] / (2 * P.arm)])
            x, _ = box_qp(2 * M.T @ W @ M, -2 * M.T @ W @ target, np.zeros(2), np.full(2, 10.0))
            np.testing.assert_allclose(U[j], x, atol=1e-9)


def test_attitude_priority_keeps_a_feasible_torque_exactly():
    T = np.array([1.0, 19.0, 6.0, 30.0])
    tau = np.array([0.8, -0.8, 1.5, 0.1])
    U = allocate_attitude_priority(T, tau, P)
    assert np.all((U >= 0) & (U <= 10))
    np.testing.assert_allclose(P.arm * (U[:, 0] - U[:, 1]), tau, atol=1e-12)


def test_law_equals_the_linear_lqr_near_hover():
    """Small errors: no saturation is active, u = u* + K e exactly."""
    ctrl = quadsim.scenario("lqr_hover").controller()
    ctrl = ctrl.hyp[0][2] if hasattr(ctrl, "hyp") else ctrl   # the no-delay, no-lag design
    rng = np.random.default_rng(1)
    for _ in range(20):
        e = rng.normal(size=6) * np.array([0.01, 0.02, 0.01, 0.02, 0.005, 0.01])
        u = lqr_control(e, np.zeros(6), hover_control(P), ctrl.K, P, error_limit=ctrl.error_limit,
                        allocation="weighted", torque_weight=ctrl.torque_weight,
                        tilt_limit=ctrl.tilt_limit, rate_limit=ctrl.rate_limit, tilt_schedule=False)
        np.testing.assert_allclose(u, hover_control(P) + ctrl.K @ e, atol=1e-12)


def test_controller_returns_finite_thrusts_in_range_for_any_state():
    ctrl = quadsim.scenario("lqr_hover").controller()
    rng = np.random.default_rng(2)
    states = list(rng.normal(size=(200, 6)) * np.array([50, 20, 50, 20, 30, 100]))
    states += [np.full(6, np.nan), np.array([0, 0, 0, 0, np.inf, 0]), np.array([1e12, 0, -1e12, 0, 1e6, 1e9])]
    for k, z in enumerate(states):
        u = ctrl(z, k)
        assert u.shape == (2,) and np.all(np.isfinite(u)), z
        assert np.all((u >= P.u_min) & (u <= P.u_max)), (z, u)


def test_integral_action_removes_the_mass_offset_on_the_model_plant():
    """Plant 20 % heavier, no disturbance: LQI settles at the origin, plain LQR does not."""
    sc = quadsim.scenario("lqr_hover")
    d = sc.extras["design"]
    plain = hover_lqr(P, np.diag(d["Q"]), d["R"] * np.eye(2))
    t_plain = quadsim.simulate(sc, controller=plain, plant="model", mismatch={"mass": 1.2})
    t_lqi = quadsim.simulate(sc, plant="model", mismatch={"mass": 1.2})
    offset = abs(t_plain.states[-1, 2])
    assert offset > 5e-3                       # the model's hover thrust is 20 % short
    assert abs(t_lqi.states[-1, 2]) < 1e-3 and np.hypot(*t_lqi.states[-1, [0, 2]]) < 1e-3


@pytest.fixture(scope="module")
def hover_runs():
    sc = quadsim.scenario("lqr_hover")
    runs = {}
    for seed in (0, 1, 2):
        runs[("nominal", seed)] = quadsim.simulate(sc, plant="mujoco", disturbance=True, seed=seed)
    for m in (0.8, 1.2):
        runs[(f"mass={m}", 3)] = quadsim.simulate(sc, plant="mujoco", disturbance=True,
                                                  mismatch={"mass": m}, seed=3)
    return sc, runs


def test_hover_without_disturbance_stays_at_the_origin():
    sc = quadsim.scenario("lqr_hover")
    traj = quadsim.simulate(sc, plant="mujoco")
    assert sc.evaluate(traj)["passed"]
    assert np.max(np.linalg.norm(traj.states[:, [0, 2]], axis=1)) < 1e-3


def test_hover_meets_the_kick_targets_on_mujoco(hover_runs):
    """Issue 3: worst distance 0.9 s after a kick <= 0.40 m, thrust in [0, 10], no divergence
    (fixed seeds; the 100-seed sweep is scripts/sweep_lqr_hover.py)."""
    from quadsim.scenarios.lqr import worst_distance_after_kicks

    sc, runs = hover_runs
    worst = {}
    for key, traj in runs.items():
        res = sc.evaluate(traj)
        assert res["passed"], (key, res)
        assert np.all((traj.controls >= 0) & (traj.controls <= 10))
        worst[key] = worst_distance_after_kicks(traj, 0.9)
    assert max(worst.values()) <= 0.40, worst
    assert np.median([worst[("nominal", s)] for s in (0, 1, 2)]) <= 0.25, worst


def _script(name):
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "scripts" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.parametrize("extra", [[], ["--recovery"]])
def test_lqr_hover_script_smoke(tmp_path, extra):
    res = _script("lqr_hover").main(["--quick", "--out", str(tmp_path)] + extra)
    assert res["calm"]["passed"] and res["kicks"]["passed"]
    assert (tmp_path / "lqr_hover_kicks.npz").exists() and (tmp_path / "lqr_hover.json").exists()


def test_sweep_lqr_hover_script_smoke(tmp_path):
    table = _script("sweep_lqr_hover").main(["--quick", "--out", str(tmp_path)])
    assert table[0]["seeds"] == 2 and table[0]["diverged"] == 0 and table[0]["worst_m"] <= 0.40
    assert (tmp_path / "sweep_lqr_hover.csv").exists()


def test_sweep_lqr_hover_script_runs_a_chosen_case_with_the_recovery_option(tmp_path):
    table = _script("sweep_lqr_hover").main(["--cases", "mass=1.2", "--seed-list", "3", "--recovery", "default",
                                             "--out", str(tmp_path)])
    assert table[0]["case"] == '{"mass": 1.2}' and table[0]["seeds"] == 1 and table[0]["worst_m"] <= 0.40


@pytest.mark.xfail(strict=True, reason="issue 3 target not met with the mass 20 % light: 5 of 100 seeds "
                   "exceed 0.40 m (seed 60: 0.53 m); docs/lqr.md, 'Left open'")
def test_hover_light_plant_worst_seed_of_the_sweep():
    from quadsim.scenarios.lqr import worst_distance_after_kicks

    traj = quadsim.simulate("lqr_hover", plant="mujoco", disturbance=True, mismatch={"mass": 0.8}, seed=60)
    assert worst_distance_after_kicks(traj, 0.9) <= 0.40


def test_lag_model_mean_thrust_matches_a_fine_integration_of_the_filter():
    """The exact mean thrust over a step and the end state of the first-order lag (vs. 10^4 Euler substeps)."""
    from controllers.lqr import ActuatorIdentifyingHover

    a0, u_in, tau, dt = np.array([1.0, 4.0]), np.array([7.0, 0.5]), 0.03, 0.01
    mean, end = ActuatorIdentifyingHover._mean_next(a0, u_in, tau, dt)
    n = 10_000
    a, acc = a0.copy(), np.zeros(2)
    for _ in range(n):
        acc += a / n
        a = a + (dt / n) * (u_in - a) / tau
    np.testing.assert_allclose(end, a, rtol=1e-3)
    np.testing.assert_allclose(mean, acc, rtol=1e-3)


@pytest.mark.parametrize("corner, expected", [({}, (0, 0.0)), ({"delay": 1}, (1, 0.0)),
                                              ({"mass": 0.7, "motor_lag": 0.03, "delay": 1}, (1, 0.03))])
def test_hover_identifies_the_actuator_on_mujoco(corner, expected):
    """With the kicks, the rate prediction error picks the plant's delay and lag (most of the run)."""
    sc = quadsim.scenario("lqr_hover")
    ctrl = sc.controller()
    traj = quadsim.simulate(sc, ctrl, plant="mujoco", disturbance=True, mismatch=corner, seed=11)
    h = traj.solver["actuator_hypothesis"].astype(int)
    names = [(d, t) for d, t, _ in ctrl.hyp]
    share = np.mean(h == names.index(expected))
    assert share > 0.9, (corner, np.bincount(h, minlength=len(names)))


def _supervised(sc):
    from quadsim.scenarios.lqr import HOVER_ACTUATOR, HOVER_RECOVERY, hover_controller

    return hover_controller(sc.params, actuator=dict(HOVER_ACTUATOR, recovery=dict(HOVER_RECOVERY)))


@pytest.mark.parametrize("corner", [{}, {"motor_lag": 0.03}])
def test_kick_recovery_supervisor_leaves_nominal_and_lagging_plants_to_the_lqr(corner):
    """Gates closed (plant not light / actuator not instant): the supervised hover sends exactly the
    actuator-identifying hover's commands."""
    sc = quadsim.scenario("lqr_hover")
    ctrl = _supervised(sc)
    a = quadsim.simulate(sc, ctrl, plant="mujoco", disturbance=True, mismatch=corner, seed=11)
    b = quadsim.simulate(sc, plant="mujoco", disturbance=True, mismatch=corner, seed=11)
    assert not np.any(a.solver["engaged"])
    np.testing.assert_array_equal(a.controls, b.controls)


def test_kick_recovery_supervisor_engages_on_the_light_plant():
    """Mass x0.8: the re-plan engages after the kicks; each engaged plan beat the LQR's own
    rollout on the re-plan's cost (a feasible sequence), and the thrust stays in [0, 10]."""
    sc = quadsim.scenario("lqr_hover")
    ctrl = _supervised(sc)
    traj = quadsim.simulate(sc, ctrl, plant="mujoco", disturbance=True, mismatch={"mass": 0.8}, seed=86)
    assert np.any(traj.solver["engaged"]) and ctrl.decisions
    assert all(d["plan_cost"] <= d["lqr_cost"] for d in ctrl.decisions)
    assert np.all((traj.controls >= 0) & (traj.controls <= 10))
    assert np.max(np.hypot(traj.states[:, 0], traj.states[:, 2])) < 1.0
    # The mass estimate (the light gate) is the plant's 0.48 kg after the first second, kicks and all:
    # the kick at step 600 (vy -0.90 m/s, rate kick 0.18 rad/s, below the rate test's 0.2) biased it
    # to 0.585 kg before the vertical kick test (vertical_kick_threshold).
    assert np.all(np.abs(traj.solver["mass_estimate"][100:] - 0.48) < 0.005)


def test_kick_recovery_supervisor_keeps_the_x07_corner_seed_25_back():
    """Mass x0.7 (an envelope corner), seed 25: the LQR(I) + identification ends in the growing
    oscillation of the light plant (leaves 1 m), the supervised re-plan recovers every kick."""
    from quadsim.scenarios.lqr import worst_distance_after_kicks

    sc = quadsim.scenario("lqr_hover")
    plain = quadsim.simulate(sc, plant="mujoco", disturbance=True, mismatch={"mass": 0.7}, seed=25)
    sup = quadsim.simulate(sc, _supervised(sc), plant="mujoco", disturbance=True, mismatch={"mass": 0.7}, seed=25)
    assert np.max(np.hypot(plain.states[:, 0], plain.states[:, 2])) > 1.0
    assert worst_distance_after_kicks(sup, 0.9) <= 0.40
    assert np.max(np.hypot(sup.states[:, 0], sup.states[:, 2])) < 1.0
