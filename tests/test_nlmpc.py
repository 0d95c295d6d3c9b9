"""Chardonnay NLMPC: its OCP pieces against finite differences, the epigraph's exactness,
and the issue's closed-loop targets on the MuJoCo plant (``chardonnay``)."""

import numpy as np
import pytest
from support import central_difference_jacobian, nominal_mujoco_run

import quadsim
from controllers.nlmpc import NUA, S, ChardonnayNLMPC, NLMPCOptions
from quadsim import chardonnay as ch
from quadsim import spill
from quadsim.params import get_params
from quadsim.scenarios.chardonnay import TARGET, terminal_errors

P = get_params("chardonnay2021")
RNG = np.random.default_rng(5)


_fd = central_difference_jacobian


def _ocp_pieces(min_compression=None):
    ctrl = ChardonnayNLMPC(P, steps=6, options=NLMPCOptions(min_compression=min_compression))
    xr = ch.rollout(np.zeros(8), np.tile([11.0, 9.5], (6, 1)), P, "rk4")
    ur = np.tile([11.0, 9.5], (6, 1))
    K = ctrl._gains(xr, ur)
    ocp, thrust = ctrl._ocp(np.zeros(8), 0.0, xr, ur, K)
    return ctrl, ocp, thrust, xr, ur, K


def test_prestabilised_dynamics_jacobians_match_finite_differences():
    _, ocp, thrust, xr, ur, K = _ocp_pieces()
    k = np.arange(6)
    z = np.concatenate([xr[:-1] + RNG.normal(scale=0.05, size=(6, 8)), RNG.uniform(0, 1, (6, 1))], 1)
    v = RNG.normal(scale=0.5, size=(6, NUA))
    A, B = ocp.jacobians(z, v, k)
    np.testing.assert_allclose(A, _fd(lambda zz: ocp.dynamics(zz, v, k), z), atol=1e-6)
    np.testing.assert_allclose(B, _fd(lambda vv: ocp.dynamics(z, vv, k), v), atol=1e-6)
    # the law u = u_ref + K (x - x_ref) + v is the identity at the warm start
    np.testing.assert_allclose(thrust(np.concatenate([xr[:-1], np.zeros((6, 1))], 1), np.zeros((6, 3)), k), ur)


def test_seated_constraint_jacobians_match_finite_differences():
    _, ocp, thrust, *_ = _ocp_pieces(min_compression=1.0)
    c = [c for c in ocp.constraints if c.name == "rod compression"][0]
    k = c.stages
    z = np.concatenate([RNG.normal(scale=0.2, size=(len(k), 8)), np.zeros((len(k), 1))], 1)
    v = RNG.normal(scale=0.5, size=(len(k), NUA))
    Gz, Gu = c.jac(z, v, k)
    np.testing.assert_allclose(Gz, _fd(lambda zz: c.fun(zz, v, k), z), atol=1e-6)
    np.testing.assert_allclose(Gu, _fd(lambda vv: c.fun(z, vv, k), v), atol=1e-6)
    # the rows are F(x_k, u_k) + F_min and F(x_{k+1}, u_k) + F_min
    u = thrust(z, v, k)
    x1 = ch.discrete_step(z[:, :8], u, P, "rk4")
    np.testing.assert_allclose(c.fun(z, v, k), np.stack([ch.rod_force(z[:, :8], u, P),
                                                         ch.rod_force(x1, u, P)], -1) + 1.0)


def test_epigraph_is_the_largest_tilt_and_the_plan_meets_its_constraints(chardonnay_run):
    """The first, full-horizon plan: s_N is the largest planned tilt, the plan rests at the target."""
    sc, traj, ctrl = chardonnay_run
    res = ctrl.first_solve[-1]
    z = res.z
    alpha = z[:, ch.TH] + z[:, ch.GA]
    assert np.all(np.abs(alpha[1:]) <= z[1:, S] + 1e-5)   # |alpha_k| <= s_k
    assert np.all(np.diff(z[:, S]) >= -1e-5)               # s is a running maximum (to the defects)
    # exactness: nothing pays for s above the largest tilt
    assert z[-1, S] == pytest.approx(np.abs(alpha).max(), abs=1e-4)
    np.testing.assert_allclose(z[-1, :8], TARGET, atol=1e-3)
    # the plan alone already keeps more than 84 % (the course rule at the control steps)
    assert 1 - np.tan(z[-1, S]) / 3.9 >= 0.84


def test_controller_returns_finite_bounded_thrusts_far_from_its_plan(chardonnay_run):
    _, _, ctrl = chardonnay_run
    u = ctrl(np.array([1.0, -1.0, 0.4, 2.0, -0.3, 1.0, -0.5, 0.3]), 99)
    assert u.shape == (2,) and np.all(np.isfinite(u)) and np.all((u >= 0) & (u <= 80))
    assert set(ctrl.info) >= {"solve_time", "iterations", "status"}
    u = ctrl(TARGET, 140)  # after the manoeuvre: hold the target, at the model's (estimated) cup mass
    assert ctrl.p.mc == pytest.approx(P.mc, rel=1e-4)  # nominal plant: the estimate stays nominal
    np.testing.assert_allclose(u, ch.hover_control(ctrl.p), atol=1e-9)


@pytest.fixture(scope="module")
def chardonnay_run():
    return nominal_mujoco_run("chardonnay")


def test_chardonnay_targets_on_mujoco(chardonnay_run):
    """Issue 6 targets: >= 84.0 % under the course rule, rest at (4, 0) within 5 cm, 5 cm/s, 0.05 rad."""
    sc, traj, _ = chardonnay_run
    assert traj.fine is not None and len(traj.fine) == 20 * sc.steps + 1  # every physics step
    assert spill.kept_percent(traj) >= 84.0
    err = terminal_errors(traj)
    assert err["rn"] <= 0.05 and err["rd"] <= 0.05
    assert err["speed"] <= 0.05 and err["angle"] <= 0.05
    assert np.all((traj.controls >= 0) & (traj.controls <= 80)) and not traj.clipped.any()
    assert sc.evaluate(traj)["passed"]
    # leaking variant: at most 2 s x 1.5 %/s less
    assert spill.kept_percent(traj) - 3.0 - 1e-9 <= spill.kept_percent(traj, leak=True) <= spill.kept_percent(traj)


def test_coarse_to_fine_warm_start_holds_the_coarse_solve():
    """The coarse guess: a real solve on 50 steps of 0.04 s, thrusts held over two
    fine steps, states interpolated linearly between the coarse nodes."""
    p = get_params("chardonnay2021")
    o = NLMPCOptions(first_coarse=2, first_coarse_iterations=3, cache_first_plan=False)
    ctrl = ChardonnayNLMPC(p, steps=100, target=TARGET, options=o)
    x0 = np.zeros(ch.NX)
    xr, ur, sigma = ctrl._coarse_guess(x0)
    assert xr.shape == (101, ch.NX) and ur.shape == (100, ch.NU) and sigma.shape == (100,)
    np.testing.assert_array_equal(ur[0::2], ur[1::2])
    assert np.all(sigma >= 0.0) and np.all(ur >= p.u_min) and np.all(ur <= p.u_max)
    np.testing.assert_allclose(xr[1::2], 0.5 * (xr[0:-1:2] + xr[2::2]), atol=1e-12)
    assert not np.allclose(ur, ch.hover_control(p))  # it moved away from hover


def test_levenberg_marquardt_first_solve_returns_a_plan_that_reaches_the_target():
    """``first_lm``: the returned plan is the best chunk that, flown on the model through its
    stabilising law, reaches the target; the weight shrank after each improvement."""
    o = NLMPCOptions(first_lm=(1e-3, 1e-7, 0.1, 3.0), first_iterations=15, cache_first_plan=False)
    ctrl = ChardonnayNLMPC(P, steps=100, target=TARGET, options=o)
    plan = ctrl.plan_from(np.zeros(ch.NX))
    scores = [s for _, s in ctrl.first_lm_log]
    assert np.isfinite(min(scores)), ctrl.first_lm_log
    xs = ch.rollout(np.zeros(ch.NX), ctrl._u_ref, P, "rk4")   # the plan's thrusts, open loop
    np.testing.assert_allclose(xs, plan, atol=1e-9)          # the plan is the flown trajectory
    err = np.abs(plan[-1] - TARGET)
    assert np.all(err[[ch.RN, ch.RD, ch.VN, ch.VD, ch.TH, ch.GA]] <= 0.02)
    assert np.max(np.abs(ch.cup_tilt(plan))) == pytest.approx(min(scores), abs=1e-12)
    rhos = [r for r, _ in ctrl.first_lm_log]
    improved = [i for i in range(1, len(scores)) if scores[i] < min(scores[:i])]
    assert all(rhos[i + 1] < rhos[i] for i in improved if i + 1 < len(rhos))


def test_cup_mass_fit_is_rejected_when_the_cup_does_not_explain_the_flight(chardonnay_run):
    """On the nominal plant the fit is kept (residual ~1e-5); with a 20 ms motor lag no cup mass
    explains the transitions (residual ~1): the estimate goes back to the prior for the rest of
    the run, no re-optimising re-solve is spent on it, and the flight still ends near the target
    (before this test a lagging plant drove the estimate 0.75..1.47 kg and 1-13 s per step)."""
    sc, _, nominal = chardonnay_run
    assert not nominal.mass_fit_rejected and max(nominal.mass_fit_residuals) < 1e-3
    ctrl = sc.controller()
    traj = quadsim.simulate(sc, controller=ctrl, plant="mujoco", mismatch=quadsim.Mismatch(motor_lag=0.02))
    assert ctrl.mass_fit_rejected and max(ctrl.mass_fit_residuals) > 0.1
    assert ctrl.mass_estimates[-1] == P.mc and ctrl._boosts == 0
    assert spill.kept_percent(traj) > 60.0
    assert terminal_errors(traj)["rn"] < 0.5


def test_plan_from_guess_re_solves_a_given_plan_from_the_true_start():
    """``plan_from_guess`` (the multistart's re-solve): from the default plan as the guess the
    re-solved plan still reaches the target and is not worse; bad input is refused."""
    x0 = np.zeros(ch.NX)
    first = ChardonnayNLMPC(P, steps=100, target=TARGET)
    with pytest.raises(RuntimeError, match="no plan yet"):
        first.flown_plan(x0)
    first.plan_from(x0)
    xs, us = first.flown_plan(x0)
    tilt = float(np.max(np.abs(ch.cup_tilt(xs))))
    assert first.first_plan_tilt == pytest.approx(np.max(np.abs(ch.cup_tilt(first.plan))))
    again = ChardonnayNLMPC(P, steps=100, target=TARGET)
    again.plan_from_guess(x0, xs, us)
    ys, vs = again.flown_plan(x0)
    assert np.all(np.abs(ys[-1] - TARGET) <= 0.02)
    assert np.all((vs >= P.u_min) & (vs <= P.u_max))
    assert np.max(np.abs(ch.cup_tilt(ys))) <= tilt + 1e-3
    with pytest.raises(ValueError, match="needs states"):
        again.plan_from_guess(x0, xs[:-1], us)


@pytest.mark.parametrize("seed", [1, 2])
def test_first_solve_from_a_start_not_at_rest_reaches_the_target(seed):
    """The first solve's hover guess is flown under the hover LQR: an open-loop hover rollout
    from a start 1 cm / 0.01 rad off rest lets the cup fall over, and the LM solve from it
    ended at tilts of 0.7-4.8 rad on 5 of 6 such starts (seeds 0-5; these two included)."""
    x0 = 0.01 * np.random.default_rng(seed).standard_normal(ch.NX)
    ctrl = ChardonnayNLMPC(P, steps=100, target=TARGET, options=NLMPCOptions(cache_first_plan=False))
    ctrl.plan_from(x0)
    xs, _ = ctrl.flown_plan(x0)
    err = np.abs(xs[-1] - TARGET)[[ch.RN, ch.RD, ch.VN, ch.VD, ch.TH, ch.GA]]
    assert np.all(err <= 0.02), err
    assert np.max(np.abs(ch.cup_tilt(xs))) < 0.6            # about 84 % kept, as from rest
    with pytest.raises(ValueError, match="first_guess"):
        ChardonnayNLMPC(P, steps=6, options=NLMPCOptions(first_guess="nope")).plan_from(x0)


def test_model_memo_returns_the_model_and_follows_a_changed_cup_mass():
    """``_model`` (memoized step and Jacobians): equal to the model's own functions, and a
    new cup mass in the controller's model (the estimate) is never answered from the cache."""
    ctrl = ChardonnayNLMPC(P, steps=6, target=TARGET)
    x = RNG.standard_normal((6, ch.NX)) * 0.1
    u = np.tile([11.0, 9.5], (6, 1))
    A, B = ctrl._model("jac", x, u)
    A0, B0 = ch.jacobians(x, u, P, "rk4")
    np.testing.assert_array_equal(A, A0)
    np.testing.assert_array_equal(B, B0)
    np.testing.assert_array_equal(ctrl._model("step", x, u), ch.discrete_step(x, u, P, "rk4"))
    ctrl.p = P.replace(mc=1.1 * P.mc)
    np.testing.assert_array_equal(ctrl._model("step", x, u), ch.discrete_step(x, u, ctrl.p, "rk4"))
    assert not np.allclose(ctrl._model("step", x, u), ch.discrete_step(x, u, P, "rk4"))
