"""Time-varying LQ tracking: against the stationary LQR, a stacked least-squares solve, and MuJoCo."""

import numpy as np
import pytest

import quadsim
from controllers.lqr import dlqr
from controllers.tvlqr import RecoveryReplanner, TVLQRController, plan_tvlqr
from quadsim.params import get_params
from quadsim.planar import discrete_step, hover_control, jacobians
from quadsim.references import circle, flat_reference, naive_reference
from quadsim.scenarios.lqr import recovery_times

P = get_params("ilqr2022")
Q = np.diag([10, 1, 10, 1, 10, 1.0])
R = 0.1 * np.eye(2)


def test_plan_about_hover_equals_the_stationary_lqr():
    """With the default terminal cost (the stationary cost-to-go) every stage is the DARE gain."""
    N = 50
    zb = np.zeros((N + 1, 6))
    ub = np.tile(hover_control(P), (N + 1, 1))
    plan = plan_tvlqr(P, zb, ub, Q, R)
    A, B = jacobians(zb[0], ub[0], P)
    g = dlqr(A, B, Q, R)
    np.testing.assert_allclose(plan.K, np.broadcast_to(g.K, plan.K.shape), atol=1e-7)
    np.testing.assert_allclose(plan.k, 0.0, atol=1e-12)
    np.testing.assert_allclose(plan.c, 0.0, atol=1e-15)


@pytest.mark.parametrize("method", ["euler", "rk4"])
def test_tracker_policy_is_the_stacked_least_squares_optimum(method):
    """A short horizon along the flat circle with the pi/4 cost target (nonzero c and q):
    the backward pass's closed-loop rollout equals the optimum of the stacked problem."""
    N = 25
    flat = flat_reference(circle(), P, N)
    naive = naive_reference(circle(), P, N, theta=np.pi / 4)
    plan = plan_tvlqr(P, flat.states, flat.controls, Q, R, z_des=naive.states, method=method)
    A, B = jacobians(flat.states[:-1], flat.controls[:-1], P, method)
    c = discrete_step(flat.states[:-1], flat.controls[:-1], P, method) - flat.states[1:]
    off = naive.states - flat.states
    QN = plan.P[N]
    dz0 = np.array([0.05, -0.1, 0.02, 0.1, 0.03, -0.2])
    # dz_n = G_n dz0 + H_n U + h_n (U stacks du_0..du_{N-1})
    nx, nu = 6, 2
    G = [np.eye(nx)]
    H = [np.zeros((nx, N * nu))]
    h = [np.zeros(nx)]
    for n in range(N):
        Hn = A[n] @ H[-1]
        Hn[:, n * nu:(n + 1) * nu] += B[n]
        G.append(A[n] @ G[-1])
        H.append(Hn)
        h.append(A[n] @ h[-1] + c[n])
    # cost = sum 1/2 |dz_n - off_n|_Q^2 + 1/2 |du_n|_R^2 + 1/2 |dz_N - off_N|_QN^2: normal equations.
    lhs = np.kron(np.eye(N), R)
    rhs = np.zeros(N * nu)
    for n in range(N + 1):
        W = QN if n == N else Q
        lhs += H[n].T @ W @ H[n]
        rhs -= H[n].T @ W @ (G[n] @ dz0 + h[n] - off[n])
    U = np.linalg.solve(lhs, rhs).reshape(N, nu)
    dz = dz0.copy()
    for n in range(N):
        du = plan.K[n] @ dz + plan.k[n]
        np.testing.assert_allclose(du, U[n], atol=1e-8)
        dz = A[n] @ dz + B[n] @ du + c[n]


def test_tracker_on_its_own_model_tracks_exactly():
    """RK4 plan on the RK4 model plant, starting on the reference: only the LQ trade-off of the
    flat reference's RK4 residual (|c_n| ~ 1e-8 per step) is left."""
    sc = quadsim.scenario("tvlqr_circle")
    flat = flat_reference(circle(), P, sc.steps)
    plan = plan_tvlqr(P, flat.states, flat.controls, Q, R, method="rk4")
    from quadsim.plant import ModelPlant

    plant = ModelPlant(P, method="rk4")
    z = plant.reset(flat.states[0])
    ctrl = TVLQRController(P, plan)
    err = 0.0
    for i in range(200):
        z = plant.step(ctrl(z, i))
        err = max(err, np.max(np.abs(z - flat.states[i + 1])))
    assert err < 1e-5


def test_tracker_returns_finite_thrusts_in_range_for_any_state_and_step():
    ctrl = quadsim.scenario("tvlqr_circle").controller()
    rng = np.random.default_rng(0)
    for i in list(range(0, 1000, 37)) + [999, 1000, 5000]:
        for z in [rng.normal(size=6) * 30, np.full(6, np.nan), np.array([0, 0, 0, 0, 1e9, 1e9])]:
            u = ctrl(z, i)
            assert u.shape == (2,) and np.all(np.isfinite(u)) and np.all((u >= 0) & (u <= 10)), (i, z, u)


@pytest.fixture(scope="module")
def circle_runs():
    sc = quadsim.scenario("tvlqr_circle")
    runs = {m: quadsim.simulate(sc, plant="mujoco", mismatch={"mass": m}) for m in (1.0, 0.8, 1.2)}
    runs["kicks"] = [quadsim.simulate(sc, plant="mujoco", disturbance=True, seed=s) for s in (0, 1)]
    return sc, runs


@pytest.mark.parametrize("mass", [1.0, 0.8, 1.2])
def test_circle_rms_within_1cm_on_mujoco(circle_runs, mass):
    """Issue 3: position RMS <= 1 cm after the first second, also with the mass 20 % off."""
    sc, runs = circle_runs
    traj = runs[mass]
    assert quadsim.metrics.tracking_rms(traj, t_from=1.0) <= 0.01
    assert sc.evaluate(traj)["passed"]


def test_circle_recovers_from_kicks(circle_runs):
    """What the tracker achieves under the course kicks: no divergence, thrust in range,
    back within 5 cm within 1 s of most kicks and within 15 cm 1 s after every kick (the plain
    TVLQR tracker, without the re-planner, already meets these: 60 % and 15 cm)."""
    sc, runs = circle_runs
    rec = np.concatenate([recovery_times(t) for t in runs["kicks"]])
    for traj in runs["kicks"]:
        assert traj.ok and np.all((traj.controls >= 0) & (traj.controls <= 10))
        assert np.max(quadsim.metrics.distance_after_kicks(traj, 1.0)) <= 0.15
    assert np.mean(rec <= 1.0) >= 0.6, rec


def test_circle_back_within_5cm_within_1s_of_every_kick(circle_runs):
    """Issue 3 on the fixed seeds 0 and 1 (20 kicks), with the re-planner (the 20-seed figure,
    not every kick, is in docs/lqr.md)."""
    sc, runs = circle_runs
    rec = np.concatenate([recovery_times(t) for t in runs["kicks"]])
    assert np.all(rec <= 1.0), rec
    for traj in runs["kicks"]:
        assert np.all(traj.solver["fallback"] == 0)     # the model check does not fire on the nominal plant


def test_replanner_estimates_the_plant_mass_and_stays_in_range_on_the_model_plant():
    """The re-planner's thrust-gain estimate converges to the plant's true mass (the model
    plant with mass x0.8: 0.48 kg, unknown to the controller), and every command is a finite
    thrust pair inside [0, 10] while it recovers from the kicks."""
    sc = quadsim.scenario("tvlqr_circle")
    ctrl = sc.controller()
    assert isinstance(ctrl, RecoveryReplanner)
    traj = quadsim.simulate(sc, ctrl, plant="model", disturbance=True, mismatch={"mass": 0.8}, seed=3,
                            duration=3.0)
    assert traj.ok and np.all(np.isfinite(traj.controls))
    assert np.all((traj.controls >= 0) & (traj.controls <= 10))
    m = traj.solver["mass_estimate"]
    assert abs(m[-1] - 0.8 * P.mass) < 0.01 * P.mass, m[-1]
    # A kick (every 1 s) triggers a converged solve; the steps between are warm re-solves.
    kicks = np.asarray(traj.kick_steps)
    assert np.all(traj.solver["replan"][kicks[kicks + 1 < len(traj.controls)] + 1] == 1)


def test_replanner_kick_solve_from_several_guesses_keeps_the_cheapest():
    """Every initial guess of the converged solve after a kick gives a feasible plan; the one kept
    is the cheapest of them (the multi-start option), and the plan starts at the measured state."""
    from quadsim.scenarios.lqr import CIRCLE_REPLAN, _tvlqr_controller

    sc = quadsim.scenario("tvlqr_circle")
    z0 = sc.x0.copy()
    z0[[1, 3, 5]] += [0.8, -0.6, 0.9]
    costs = {}
    for g in RecoveryReplanner.GUESSES:
        ctrl = _tvlqr_controller(sc, replan=dict(CIRCLE_REPLAN, guesses=(g,), warmup=None, max_iter=40))
        u = ctrl(z0, 0)
        _, zs, us, _ = ctrl.plan
        assert np.all((us >= 0) & (us <= 10)) and np.all(np.isfinite(zs)) and np.allclose(zs[0], z0)
        assert u.shape == (2,) and np.all((u >= 0) & (u <= 10))
        costs[g] = _plan_cost(ctrl, 0)
    multi = _tvlqr_controller(sc, replan=dict(CIRCLE_REPLAN, guesses=RecoveryReplanner.GUESSES, warmup=None,
                                              max_iter=40))
    multi(z0, 0)
    assert _plan_cost(multi, 0) <= min(c for g, c in costs.items() if g != "shifted") * (1 + 1e-9)


def _plan_cost(ctrl, i):
    _, zs, us, _ = ctrl.plan
    pm = ctrl.p.replace(mass=ctrl.mass_estimate)
    cost = ctrl._cost(i, ctrl.H, pm, ctrl.Q, ctrl.Q_late, ctrl.deadline_steps, ctrl.P_early, ctrl.P_plan)
    return float(cost.value(zs, us))


def test_replanner_falls_back_to_the_tracker_when_the_thrust_lags():
    """The plans assume thrust that acts at once.  With a 20 ms motor lag the one-step prediction
    error stays large and the re-planner hands over to the plain TVLQR tracker (which recovers
    without diverging); on the nominal plant the check never fires (seeds 0, 1 above)."""
    sc = quadsim.scenario("tvlqr_circle")
    ctrl = sc.controller()
    traj = quadsim.simulate(sc, ctrl, plant="mujoco", disturbance=True, mismatch={"motor_lag": 0.02}, seed=0,
                            duration=3.0)
    fb = traj.solver["fallback"]
    assert fb[-1] == 1 and np.argmax(fb > 0) < 100, np.argmax(fb > 0)
    assert traj.ok and np.max(quadsim.metrics.distance_after_kicks(traj, 1.0)) <= 0.2


def test_pi4_tracks_position_but_cannot_hold_theta():
    """Holding theta = pi/4 would accelerate the drone sideways at g tan(pi/4) = g: the tracker
    keeps x, y on the circle and theta near the circle's own tilt (|theta| <= 0.04 rad) until the
    end of the horizon, where no future tracking cost is left and it tilts towards pi/4."""
    sc = quadsim.scenario("tvlqr_circle_pi4")
    traj = quadsim.simulate(sc, plant="mujoco")
    assert sc.evaluate(traj)["passed"]
    assert quadsim.metrics.tracking_rms(traj, t_from=1.0) <= 0.05
    flat = flat_reference(circle(), P, sc.steps)
    mid = slice(100, 900)
    assert np.max(np.abs(traj.states[mid, 4] - flat.states[mid, 4])) < 0.1
    assert np.min(np.abs(traj.states[mid, 4] - np.pi / 4)) > 0.5
    assert traj.states[-1, 4] > flat.states[-1, 4] + 0.2


def test_track_circle_script_smoke(tmp_path):
    from support import load_script

    mod = load_script("track_circle")
    res = mod.main(["--quick", "--compare-naive", "--out", str(tmp_path)])
    assert res["tvlqr_circle/flat/calm"]["position_rms_after_1s_m"] <= 0.01
    assert res["tvlqr_circle/naive/calm"]["position_rms_after_1s_m"] <= 0.01
    assert (tmp_path / "track_circle.json").exists()
