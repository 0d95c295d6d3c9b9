"""The looping task on the MuJoCo plant: sqp_loop (SQP plan + TVLQR), mpc_loop (RTI MPC),
mpc_loop_seed, against the issue's targets on fixed seeds; plan constraint satisfaction;
the MPC's contract (bounded finite thrusts from any state, failed QPs never applied);
and smoke runs of the scripts."""

import importlib.util
from pathlib import Path

import numpy as np
import pytest
from support import load_script

import quadsim
from controllers.sqp import SQPStatus
from quadsim.scenarios import loop as L

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def sqp_loop():
    return quadsim.scenario("sqp_loop")


@pytest.fixture(scope="module")
def mpc_loop():
    sc = quadsim.scenario("mpc_loop")
    sc.extras["plan_fn"]()          # plan once for the module
    return sc


def _failed(ev):
    return [c for c in ev["checks"] if not c["passed"]]


def test_sqp_loop_plan_is_feasible(sqp_loop):
    z, u, res = sqp_loop.extras["plan"]()
    p = sqp_loop.params
    assert res.status is SQPStatus.CONVERGED and res.kkt.converged
    n = L.LOOP_DESIGN["steps"]
    assert np.all(u[:n] >= p.u_min + 0.3 - 1e-7) and np.all(u[:n] <= p.u_max - 0.3 + 1e-7)
    assert np.min(z[:, 2]) >= -1e-7
    np.testing.assert_allclose(z[n], [0, 0, 0, 0, 2 * np.pi, 0], atol=1e-6)
    from quadsim.planar import discrete_step

    np.testing.assert_allclose(z[1:n + 1], discrete_step(z[:n], u[:n], p, "rk4"), atol=1e-6)
    assert np.max(z[:, 2]) > 1.0                            # a loop, not a flip in place


def test_sqp_loop_on_mujoco_meets_the_targets(sqp_loop):
    traj = quadsim.simulate(sqp_loop, plant="mujoco")
    ev = sqp_loop.evaluate(traj)
    assert ev["passed"], _failed(ev)


def test_mpc_loop_plan_is_feasible(mpc_loop):
    z, u = mpc_loop.extras["plan_fn"]()
    p = mpc_loop.params
    from quadsim.planar import discrete_step

    assert np.all(u >= p.u_min) and np.all(u <= p.u_max)
    assert np.min(z[:, 2]) >= -1e-7
    np.testing.assert_allclose(z[1:], discrete_step(z[:-1], u, p, "rk4"), atol=1e-5)
    assert z[mpc_loop.steps, 4] > 2 * np.pi * (L.MPC_DESIGN["loops"] - 0.2)


class _Checked:
    """Wraps the MPC: every plan must satisfy the thrust bounds; records the plans."""

    def __init__(self, ctrl):
        self.ctrl = ctrl
        self.worst = 0.0

    def __call__(self, z, i):
        u = self.ctrl(z, i)
        res = self.ctrl.last_result
        p = self.ctrl.p
        if res.ok:
            self.worst = max(self.worst, float(np.max(p.u_min - res.u)), float(np.max(res.u - p.u_max)))
        assert self.ctrl.plan.shape == (self.ctrl.cfg.N + 1, 6)
        self.info = self.ctrl.info
        self.plan = self.ctrl.plan
        return u


def test_mpc_loop_nominal_on_mujoco(mpc_loop):
    ctrl = _Checked(mpc_loop.controller())
    traj = quadsim.simulate(mpc_loop, controller=ctrl, plant="mujoco")
    ev = mpc_loop.evaluate(traj)
    assert ev["passed"], _failed(ev)
    assert ctrl.worst <= 1e-7                               # every plan inside [0, 10]
    assert set(traj.solver) >= {"solve_time", "iterations", "status"}
    assert np.all(traj.solver["status"] < 2)                # no failed QP


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_mpc_loop_recovers_from_the_course_kicks(mpc_loop, seed):
    traj = quadsim.simulate(mpc_loop, plant="mujoco", disturbance=True, seed=seed)
    ev = mpc_loop.evaluate(traj, disturbance=True)
    assert ev["passed"], _failed(ev)


def test_mpc_loop_envelope_heavy_and_lagging(mpc_loop):
    traj = quadsim.simulate(mpc_loop, plant="mujoco", mismatch={"mass": 1.2, "motor_lag": 0.02})
    ev = mpc_loop.evaluate(traj)
    assert ev["passed"], _failed(ev)


def test_mpc_loop_seed_within_25_percent_of_the_full_horizon_optimum():
    sc = quadsim.scenario("mpc_loop_seed")
    opt_cost, z_opt, u_opt = sc.extras["full_horizon_optimum"]()
    traj = quadsim.simulate(sc, plant="mujoco")
    ev = sc.evaluate(traj)
    assert ev["passed"], _failed(ev)
    # the optimum is an optimum: the MPC's own closed loop cannot beat it by much on the model
    assert L.closed_loop_cost(traj) >= 0.95 * opt_cost


def test_converged_mode_meets_the_kkt_tolerances(mpc_loop):
    ctrl = L._mpc_controller(mpc_loop, "converged")
    z = mpc_loop.x0.copy()
    for i in range(3):
        ctrl(z, i)
        res = ctrl.last_result
        assert res.status is SQPStatus.CONVERGED
        assert res.kkt.stationarity <= ctrl.cfg.tol_stationarity
        z = res.z[1]


def test_mpc_returns_bounded_thrust_from_any_state(mpc_loop):
    ctrl = mpc_loop.controller()
    for z in ([3.0, -2.0, -0.5, 4.0, np.pi, 8.0], [0.0, 0.0, 5.0, 0.0, -2.0, -6.0], [np.nan] * 6):
        u = ctrl(np.array(z, float), 10)
        assert u.shape == (2,) and np.all(np.isfinite(u))
        assert np.all(u >= 0.0) and np.all(u <= 10.0)


def test_a_failed_qp_is_never_applied(mpc_loop, monkeypatch):
    ctrl = mpc_loop.controller()
    z = mpc_loop.x0.copy()
    u0 = ctrl(z, 0)
    prev_u = ctrl.last_result.u.copy()
    from controllers.qp import QPResult, QPStatus

    def failing(self, qpd, vec=None):
        n = len(qpd["lb"])
        return QPResult(QPStatus.PRIMAL_INFEASIBLE, np.full(n, 1e3), np.zeros(0), np.zeros(0), np.zeros(n),
                        0, 0.0, np.inf, np.inf)

    from controllers import sqp

    monkeypatch.setattr(sqp.SQP, "_solve_qp", failing)
    u1 = ctrl(ctrl.last_result.z[1], 1)
    assert ctrl.info["status"] >= 2
    np.testing.assert_allclose(u1, np.clip(prev_u[1], 0, 10))   # the shifted previous plan
    assert u0.shape == u1.shape


def _run_script(name, *args):
    return load_script(name).main(list(args))


def test_scripts_smoke(tmp_path):
    rows = _run_script("rotating_vector", "--N", "2", "--out", str(tmp_path))
    assert rows[0]["max_error"] < 1e-8
    res = _run_script("mpc_loop", "--quick", "--out", str(tmp_path))
    assert res[0]["qp_failures"] == 0
    rep = _run_script("sqp_loop", "--no-record", "--plant", "model", "--out", str(tmp_path))
    assert rep["sqp"]["status"] == "converged"
    if importlib.util.find_spec("casadi") is not None:
        out = _run_script("bench_mpc", "--quick", "--plant", "model", "--out", str(tmp_path))
        assert set(out["results"]) >= {"ours_rti", "ours_converged", "casadi_sqpmethod_qrqp"}
