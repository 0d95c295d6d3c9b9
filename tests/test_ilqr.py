"""iLQR: against closed forms on a linear system, its own guarantees, and the waypoint targets on MuJoCo.

References and tolerances:
- linear dynamics, quadratic cost: one Gauss-Newton step is the exact LQ
  solution, so iLQR's cost after iteration 1 equals the optimum of the same
  problem written as one least-squares problem in the controls (1e-8
  relative), the next iteration changes nothing, and for a long horizon the
  first gain is scipy's DARE gain (1e-6);
- the scalar forward rollouts equal :func:`quadsim.planar.rollout` (1e-12);
- costs decrease monotonically within each continuation stage; the plan
  stays inside the thrust box, also when the box binds;
- on the MuJoCo plant (no disturbance) both scenarios meet the issue's
  targets (5 cm, 0.05 rad at t = 5 s and at T).
"""

import numpy as np
import pytest
import scipy.linalg

import quadsim
from controllers.ilqr import ILQRResult, PlanarModel, PlanTracker, Status, ilqr
from quadsim.costs import QuadraticCost, Waypoint, waypoint_cost
from quadsim.params import get_params
from quadsim.planar import hover_control, jacobians, rollout

P = get_params("ilqr2022")


class LinearModel:
    """``z' = A z + B u + c`` (time-invariant), the model protocol of :func:`ilqr` in plain numpy."""

    def __init__(self, A, B, c, u_min=-np.inf, u_max=np.inf):
        self.A, self.B, self.c = A, B, c
        self.u_min, self.u_max = u_min, u_max

    def rollout(self, z0, us):
        zs = [np.asarray(z0, float)]
        for u in us:
            zs.append(self.A @ zs[-1] + self.B @ u + self.c)
        return np.array(zs)

    def policy_rollout(self, z0, zs_old, us_old, K, k, alpha):
        zs, us = [np.asarray(z0, float)], []
        for n in range(len(us_old)):
            u = np.clip(us_old[n] + alpha * k[n] + K[n] @ (zs[-1] - zs_old[n]), self.u_min, self.u_max)
            us.append(u)
            zs.append(self.A @ zs[-1] + self.B @ u + self.c)
        return np.array(zs), np.array(us)

    def jacobians(self, zs, us):
        N = len(us)
        return np.broadcast_to(self.A, (N,) + self.A.shape), np.broadcast_to(self.B, (N,) + self.B.shape)


def _hover_linear_model():
    uh = hover_control(P)
    A, B = jacobians(np.zeros(6), uh, P)
    # Affine so that u = u_hover keeps z = 0: c = -B u_hover.
    return LinearModel(A, B, -B @ uh), A, B, uh


def _least_squares_optimum(model, cost, z0):
    """Minimise J over the controls directly: z = Phi z0 + Gamma u + offsets, J quadratic in u."""
    N = cost.N
    nx, nu = cost.z_ref.shape[1], cost.u_ref.shape[1]
    cols = []
    base = model.rollout(z0, np.zeros((N, nu)))
    for j in range(N * nu):
        e = np.zeros(N * nu)
        e[j] = 1.0
        cols.append((model.rollout(np.zeros(nx), e.reshape(N, nu)) -
                     model.rollout(np.zeros(nx), np.zeros((N, nu)))).ravel())
    G = np.array(cols).T  # d(zs)/d(us)
    sq = np.sqrt(np.einsum("nii->ni", cost.Q)).ravel()  # diagonal weights
    sr = np.sqrt(np.einsum("nii->ni", cost.R)).ravel()
    M = np.vstack([sq[:, None] * G, np.diag(sr)])
    rhs = np.concatenate([sq * (cost.z_ref - base).ravel(), sr * cost.u_ref.ravel()])
    u = np.linalg.lstsq(M, rhs, rcond=None)[0].reshape(N, nu)
    return cost.value(model.rollout(z0, u), u), u


def test_linear_system_converges_in_one_iteration_to_the_lq_optimum():
    model, A, B, uh = _hover_linear_model()
    N = 150
    wps = [Waypoint(0.8, [0.5, 0, 0.3, 0, 0.1, 0], [100, 0, 100, 0, 100, 0]),
           Waypoint(N * P.dt, np.zeros(6), 100.0)]
    cost = waypoint_cost(N, P.dt, wps, running_state_weight=[1, 0.1, 1, 0.1, 1, 0.1],
                         control_weight=[0.1, 0.1], u_nominal=uh)
    z0 = np.array([0.2, 0.0, -0.1, 0.0, 0.0, 0.0])
    res = ilqr(model, cost, z0, np.tile(uh, (N, 1)), rtol=1e-9)
    J_star, u_star = _least_squares_optimum(model, cost, z0)
    assert res.log[0].alpha == 1.0
    assert res.costs[1] == pytest.approx(J_star, rel=1e-8)
    np.testing.assert_allclose(res.us, u_star, atol=1e-6)
    assert res.converged and res.iterations <= 2
    # a second iteration (if any) did not move the cost
    assert res.costs[-1] == pytest.approx(res.costs[1], rel=1e-10)


def test_linear_system_gain_is_the_dare_lqr_gain():
    model, A, B, uh = _hover_linear_model()
    N = 1000
    Qd, Rd = np.array([10.0, 1.0, 10.0, 1.0, 10.0, 1.0]), np.array([1.0, 1.0])
    cost = QuadraticCost(Q=np.broadcast_to(np.diag(Qd), (N + 1, 6, 6)).copy(),
                         z_ref=np.zeros((N + 1, 6)), R=np.broadcast_to(np.diag(Rd), (N, 2, 2)).copy(),
                         u_ref=np.tile(uh, (N, 1)))
    res = ilqr(model, cost, np.array([1.0, 0, -1.0, 0, 0.2, 0]), np.tile(uh, (N, 1)), rtol=1e-12)
    Pdare = scipy.linalg.solve_discrete_are(A, B, np.diag(Qd), np.diag(Rd))
    K = -np.linalg.solve(np.diag(Rd) + B.T @ Pdare @ B, B.T @ Pdare @ A)
    np.testing.assert_allclose(res.K[0], K, rtol=1e-6, atol=1e-6)
    assert res.iterations <= 2


@pytest.mark.parametrize("compiled", [False, True], ids=["python", "numba"])
@pytest.mark.parametrize("method", ["euler", "rk4"])
def test_scalar_rollouts_equal_the_batched_model(method, compiled):
    from controllers.ilqr import _rollout_kernel

    if compiled and _rollout_kernel() is None:
        pytest.skip("numba is not installed (the optional 'fast' extra)")
    rng = np.random.default_rng(2)
    us = rng.uniform(0.0, 6.0, (300, 2))
    z0 = rng.normal(size=6)
    m = PlanarModel(P, method, compiled=compiled)
    ref = rollout(z0, us, P, method)
    np.testing.assert_allclose(m.rollout(z0, us), ref, rtol=1e-12, atol=1e-12)
    # closed-loop forward pass vs a plain loop
    K = 0.05 * rng.normal(size=(300, 2, 6))
    k = rng.normal(size=(300, 2))
    zs, u_new = m.policy_rollout(z0, ref, us, K, k, 0.5)
    z = z0.copy()
    from quadsim.planar import discrete_step
    for n in range(300):
        u = np.clip(us[n] + 0.5 * k[n] + K[n] @ (z - ref[n]), P.u_min, P.u_max)
        np.testing.assert_allclose(u_new[n], u, rtol=1e-12, atol=1e-12)
        z = discrete_step(z, u, P, method)
    np.testing.assert_allclose(zs[-1], z, rtol=1e-10, atol=1e-10)


@pytest.fixture(scope="module")
def plans():
    from quadsim.scenarios import ilqr as S

    return {name: S.plan(name) for name in ("ilqr_vertical", "ilqr_flip")}


@pytest.mark.parametrize("name", ["ilqr_vertical", "ilqr_flip"])
def test_plan_result_is_typed_converged_monotone_and_inside_the_box(plans, name):
    res = plans[name]
    assert isinstance(res, ILQRResult) and isinstance(res.status, Status) and res.converged
    with pytest.raises(AttributeError):
        res.cost = 0.0  # frozen
    assert len(res.costs) == res.iterations + 1 == len(res.log) + 1
    stages = np.array([r.stage for r in res.log])
    for s in np.unique(stages):
        c = [r.cost for r in res.log if r.stage == s]
        assert np.all(np.diff(c) <= 0.0), f"stage {s} cost increased"
    assert res.log[0].cost <= res.costs[0]
    assert np.all(res.us >= P.u_min) and np.all(res.us <= P.u_max)
    # the plan is the model's rollout of its controls (RK4, as the scenario states)
    from quadsim.scenarios import ilqr as S

    np.testing.assert_allclose(res.zs, rollout(np.zeros(6), res.us, P, S.METHOD), atol=1e-9)


def test_binding_thrust_limit_is_honoured_by_the_plan():
    """u_max = 4 N (hover 2.94 N): the limit binds, the backward pass clamps, the plan stays inside."""
    from quadsim.scenarios import ilqr as S

    _, cost, z0, us0, _ = S.problem("ilqr_vertical", scale=0.01, method="euler")
    tight = PlanarModel(P.replace(u_max=4.0))
    res = ilqr(tight, cost, z0, us0, max_iter=12)
    assert np.all(res.us >= 0.0) and np.all(res.us <= 4.0)
    assert np.any(res.us == 4.0) and sum(r.clamped for r in res.log) > 0
    assert np.all(np.diff(res.costs) <= 0.0)


def test_controller_is_fresh_and_safe_far_from_the_plan(plans):
    from quadsim.scenarios import ilqr as S

    sc = quadsim.scenario("ilqr_flip")
    c1, c2 = sc.controller(), sc.controller()
    assert c1 is not c2 and isinstance(c1, PlanTracker)
    assert S.plan("ilqr_flip") is plans["ilqr_flip"]  # planned once per process
    for z, i in ((np.full(6, 50.0), 10), (np.zeros(6), 999), (np.zeros(6), 5000)):
        u = c1(z, i)
        assert u.shape == (2,) and np.all(np.isfinite(u))
        assert np.all(u >= P.u_min) and np.all(u <= P.u_max)


@pytest.fixture(scope="module")
def mujoco_runs(plans):
    return {name: quadsim.simulate(quadsim.scenario(name), plant="mujoco") for name in plans}


@pytest.mark.parametrize("name", ["ilqr_vertical", "ilqr_flip"])
def test_waypoint_targets_on_mujoco(mujoco_runs, name):
    from quadsim.metrics import waypoint_errors

    traj = mujoco_runs[name]
    errs = waypoint_errors(traj)
    assert [e["time"] for e in errs] == [5.0, 10.0]
    for e in errs:
        assert e["position"] <= 0.05, e
        assert e["angle"] <= 0.05, e
    assert quadsim.scenario(name).evaluate(traj)["passed"]
    # the tracker saturates only where the plan itself rides a thrust limit
    from quadsim.scenarios import ilqr as S

    us = S.plan(name).us
    on_bound = np.any((us <= P.u_min + 1e-9) | (us >= P.u_max - 1e-9), axis=1)
    sat = traj.solver["saturated"] > 0
    assert not np.any(sat & ~on_bound)


from support import load_script as _script  # noqa: E402


def test_ilqr_flip_script_smoke(tmp_path, plans):
    summary = _script("ilqr_flip").main(["--quick", "--out", str(tmp_path)])
    assert summary["plan"]["status"].startswith("CONVERGED")
    for f in ("ilqr_flip_plan.png", "ilqr_flip_closed_loop.png", "ilqr_flip.npz", "ilqr_flip.json"):
        assert (tmp_path / f).stat().st_size > 0, f


def test_ilqr_vertical_script_records_and_passes(tmp_path, plans):
    summary = _script("ilqr_vertical").main(["--out", str(tmp_path)])
    assert summary["passed"]
    rrd = tmp_path / "ilqr_vertical.rrd"
    assert rrd.stat().st_size > 10_000
    from rerun.chunk import RrdReader  # the recording reads back whole

    assert RrdReader(str(rrd)).recordings()


def test_bench_ilqr_script_smoke(tmp_path, plans):
    pytest.importorskip("casadi")
    report = _script("bench_ilqr").main(["--quick", "--out", str(tmp_path)])
    entry = report["tasks"]["ilqr_vertical"]
    assert entry["ilqr"]["iterations"] > 0 and entry["ilqr"]["status"].startswith("CONVERGED")
    assert entry["ipopt"]["iterations"] == 3 and entry["ratio_ipopt_over_ilqr"] > 0
    assert (tmp_path / "bench_ilqr.json").exists()


def test_disturbance_study_script_smoke(tmp_path, plans):
    summary = _script("ilqr_disturbance_study").main(["--quick", "--out", str(tmp_path)])
    tv, rp = summary["ilqr_vertical [tvlqr]"], summary["ilqr_vertical [replan]"]
    # re-planning lands the t = 5 s waypoint closer on these seeds
    assert rp["t5_position"]["max"] < tv["t5_position"]["max"]
    assert (tmp_path / "disturbance_study.png").exists()


def test_bad_initial_guess_is_rejected_with_the_expected_shape():
    from quadsim.scenarios import ilqr as S

    model, cost, z0, us0, _ = S.problem("ilqr_vertical")
    with pytest.raises(ValueError, match=r"shape \(1000, 2\)"):
        ilqr(model, cost, z0, us0[:-1])
    res = ilqr(model, cost, z0, us0, max_iter=0)
    assert res.status is Status.MAX_ITERATIONS and res.iterations == 0 and len(res.costs) == 1
