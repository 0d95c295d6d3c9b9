r"""``ilqr_vertical`` and ``ilqr_flip``: waypoint tasks planned by iLQR (seeds 001, 002, Part 4).

Parameter set ``ilqr2022``, ``T = 10 s``, ``N = 1000``, from rest at the origin,
initial guess the hover thrust on every step.

- ``ilqr_vertical``: ``theta = pi/2`` at ``(x, y) = (3, 3)`` at ``t = 5 s``,
  back at the origin at rest at ``T``.
- ``ilqr_flip``: upside down at ``(1.5, 3, theta = pi)`` at ``t = 5 s``,
  upright at ``(3, 0, theta = 2 pi)`` at rest at ``T``.

Cost (:func:`quadsim.costs.waypoint_cost`): weight ``1e4`` on ``x, y, theta``
at ``t = 5 s`` (the velocities there are free: at ``theta = pi/2`` or ``pi``
the drone cannot hold still) and on the whole state at ``T``; a running weight
``0.1`` on the position towards the origin (the course's "stay near the
origin otherwise"), ``0.01`` on the velocities, ``1`` on ``theta`` towards a
nominal attitude path, and ``0.1`` on ``u - u_hover``.  The nominal attitude
is a monotone cubic (PCHIP) through ``theta = 0`` until ``5 - 0.6 s``, the
waypoint's angle at ``5 s`` and the final angle from ``5 + 0.6 s``: it tells
the optimiser *when* to rotate (a quick manoeuvre around the waypoint rather
than a slow tilt over five seconds, during which the thrust would point
sideways).  The waypoint weights, not the nominal path, set the targets.

Execution: :class:`controllers.ilqr.PlanTracker`, ``u = clip(u_n + K_n (z - z_n))``
with TVLQR gains along the plan (:func:`controllers.ilqr.tracking_gains`).
The plan is computed once per process (:func:`plan` is cached);
``sc.controller()`` returns a fresh tracker each time.
"""

from __future__ import annotations

import functools
import math

import numpy as np

from ..costs import Waypoint, waypoint_cost
from ..metrics import waypoint_errors
from ..params import get_params
from .base import Criterion, Scenario

__all__ = ["TASKS", "problem", "stage_costs", "solve", "plan", "tracking", "replanning_controller",
           "build", "plot_plan", "script_main", "TRACKING_Q", "TRACKING_R"]

T_FINAL, STEPS = 10.0, 1000
# Diagonal weights on [x, vx, y, vy, theta, omega] at t = 5 s (velocities free) and at T.
WAYPOINT_WEIGHT_MID = (1e4, 0.0, 1e4, 0.0, 1e5, 0.0)
WAYPOINT_WEIGHT_END = (1e4, 1e4, 1e4, 1e4, 1e5, 1e4)
# The continuation's easier stages before the real cost: (waypoint-weight scale,
# running weight on the nominal attitude); see docs/ilqr.md for the measurements.
CONTINUATION = ((0.01, 10.0),)
STAGE_MAX_ITER = 25
# The plan's discretization: RK4 of the analytic model over one control period.  The
# seeds' Euler step is not flyable exactly: its position lags a zero-order-hold
# flight by about v dt / 2, which put the MuJoCo run 5-7 cm off the t = 5 s waypoint.
METHOD = "rk4"
RUNNING_STATE_WEIGHT = (0.1, 0.01, 0.1, 0.01, 1.0, 0.01)
CONTROL_WEIGHT = 0.1
ROTATION_HALF_WIDTH = 0.6  # [s] the nominal attitude changes within 5 s +- this
# TVLQR weights for executing the plan (state deviation [m, m/s, rad, rad/s], thrust [N]).
TRACKING_Q = np.diag([1e3, 3e2, 1e3, 3e2, 1e4, 1e3])
TRACKING_R = np.diag([1.0, 1.0])

TASKS = {
    "ilqr_vertical": {
        "waypoints": ((5.0, (3.0, 0.0, 3.0, 0.0, math.pi / 2, 0.0)),
                      (10.0, (0.0, 0.0, 0.0, 0.0, 0.0, 0.0))),
        "description": "iLQR plan: theta = pi/2 at (3, 3) at t = 5 s, back at the origin at rest "
                       "at T = 10 s; executed with TVLQR feedback on the plan.",
    },
    "ilqr_flip": {
        "waypoints": ((5.0, (1.5, 0.0, 3.0, 0.0, math.pi, 0.0)),
                      (10.0, (3.0, 0.0, 0.0, 0.0, 2 * math.pi, 0.0))),
        "description": "iLQR plan of a full flip: upside down at (1.5, 3) at t = 5 s, upright "
                       "(theta = 2 pi) at rest at (3, 0) at T = 10 s; TVLQR feedback on the plan.",
    },
}


def _nominal(name: str, dt: float) -> np.ndarray:
    from scipy.interpolate import PchipInterpolator

    (t1, z1), (t2, z2) = TASKS[name]["waypoints"]
    h = ROTATION_HALF_WIDTH
    t = np.arange(STEPS + 1) * dt
    theta = PchipInterpolator([0.0, t1 - h, t1, t1 + h, t2], [0.0, 0.0, z1[4], z2[4], z2[4]])(t)
    z = np.zeros((STEPS + 1, 6))
    z[:, 4] = theta
    return z


def problem(name: str, *, scale: float = 1.0, method: str = METHOD, attitude_weight: float | None = None):
    """The optimal control problem of ``name``: ``(model, cost, z0, us_init, waypoints)``.

    ``scale`` multiplies the waypoint weights (the continuation's easier stages).
    """
    from controllers.ilqr import PlanarModel

    p = get_params("ilqr2022")
    wp1, wp2 = TASKS[name]["waypoints"]
    w1 = scale * np.array(WAYPOINT_WEIGHT_MID)
    w2 = scale * np.array(WAYPOINT_WEIGHT_END)
    waypoints = [Waypoint(wp1[0], wp1[1], w1), Waypoint(wp2[0], wp2[1], w2)]
    w_run = np.array(RUNNING_STATE_WEIGHT)
    if attitude_weight is not None:
        w_run[4] = attitude_weight
    cost = waypoint_cost(STEPS, p.dt, waypoints, running_state_weight=w_run,
                         control_weight=[CONTROL_WEIGHT] * 2, u_nominal=np.full(2, p.hover_thrust),
                         z_nominal=_nominal(name, p.dt))
    us_init = np.full((STEPS, 2), p.hover_thrust)
    return PlanarModel(p, method), cost, np.zeros(6), us_init, waypoints


def stage_costs(name: str, *, method: str = METHOD, continuation=CONTINUATION) -> list:
    """The continuation's costs, the task's own last.

    Each ``continuation`` entry is a waypoint-weight scale, or ``(scale,
    attitude_weight)`` to also change the running weight on the nominal attitude.
    """
    out = []
    for stage in continuation:
        scale, att = stage if isinstance(stage, tuple) else (stage, None)
        out.append(problem(name, scale=scale, attitude_weight=att, method=method)[1])
    return out + [problem(name, method=method)[1]]


def solve(name: str, *, method: str = METHOD, continuation=CONTINUATION,
          stage_max_iter: int = STAGE_MAX_ITER, **options):
    """Solve the problem of ``name`` afresh (no cache): an :class:`controllers.ilqr.ILQRResult`."""
    from controllers.ilqr import ilqr_continuation

    model, cost, z0, us_init, _ = problem(name, method=method)
    costs = stage_costs(name, method=method, continuation=continuation)
    return ilqr_continuation(model, costs, z0, us_init, stage_max_iter=stage_max_iter, **options)


@functools.lru_cache(maxsize=None)
def plan(name: str):
    """The iLQR plan of ``name`` (an :class:`controllers.ilqr.ILQRResult`), once per process."""
    return solve(name)


@functools.lru_cache(maxsize=None)
def tracking(name: str) -> np.ndarray:
    """TVLQR gains ``[N, 2, 6]`` along the plan of ``name``."""
    from controllers.ilqr import tracking_gains

    res = plan(name)
    model = problem(name)[0]
    return tracking_gains(model, res.zs, res.us, TRACKING_Q, TRACKING_R)


def replanning_controller(name: str, **options):
    """The scenario's tracker that also re-plans when pushed off (:class:`controllers.ilqr.ReplanningTracker`)."""
    from controllers.ilqr import ReplanningTracker

    res = plan(name)
    model, cost = problem(name)[:2]
    p = model.params
    return ReplanningTracker(model, cost, res.zs, res.us, tracking(name), TRACKING_Q, TRACKING_R,
                             u_hold=np.full(2, p.hover_thrust), **options)


def _make_controller(sc: Scenario):
    from controllers.ilqr import PlanTracker

    res = plan(sc.name)
    p = sc.params
    return PlanTracker(res.zs, res.us, tracking(sc.name), p.u_min, p.u_max,
                       u_hold=np.full(2, p.hover_thrust))


def _waypoint_metric(index: int, key: str):
    return lambda traj: waypoint_errors(traj)[index][key]


def _criteria(pos_tol: float, angle_tol: float):
    out = []
    for i, t in enumerate((5.0, 10.0)):
        out.append(Criterion(f"position error at t = {t:g} s [m]", _waypoint_metric(i, "position"),
                             pos_tol))
        out.append(Criterion(f"theta error at t = {t:g} s [rad]", _waypoint_metric(i, "angle"),
                             angle_tol))
    return out


def build(name: str) -> Scenario:
    if name not in TASKS:
        raise KeyError(name)
    p = get_params("ilqr2022")
    waypoints = [(t, np.array(z, float)) for t, z in TASKS[name]["waypoints"]]
    envelope = [{"mass": 0.9}, {"mass": 1.1}]
    return Scenario(
        name=name, params=p, x0=np.zeros(6), steps=STEPS, controller_factory=_make_controller,
        reference=lambda: plan(name).zs, waypoints=waypoints,
        description=TASKS[name]["description"],
        criteria=_criteria(0.05, 0.05),
        envelope=envelope,
        extras={"plan": lambda: plan(name), "problem": lambda: problem(name),
                "envelope_criteria": _criteria(0.10, 0.10)},
    )


def plot_plan(res, path, *, title: str = "", waypoints=None, dt: float = 0.01):
    """Initial guess and final plan (states, thrusts) and the cost per iteration, to a PNG."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    from ..plots import STATE_LABELS

    N = len(res.us)
    t = np.arange(N + 1) * dt
    fig, axes = plt.subplots(5, 2, figsize=(11, 12), constrained_layout=True)
    ax = axes.ravel()
    for j in range(6):
        ax[j].plot(t, res.zs_init[:, j], color="0.6", lw=1.0, label="initial guess (hover)")
        ax[j].plot(t, res.zs[:, j], color="tab:blue", lw=1.4, label="iLQR plan")
        for tw, zw, *_ in waypoints or []:
            if j in (0, 2, 4) or abs(tw - N * dt) < 1e-9:  # mid-flight velocities are free
                ax[j].plot(tw, zw[j], "o", color="tab:orange", ms=5)
        ax[j].set_ylabel(STATE_LABELS["planar"][j])
        ax[j].grid(alpha=0.3)
    ax[0].legend(fontsize=7)
    for j in range(2):
        a = ax[6 + j]
        a.step(t[:-1], res.us_init[:, j], where="post", color="0.6", lw=1.0, label="initial guess")
        a.step(t[:-1], res.us[:, j], where="post", color="tab:blue", lw=1.2, label="plan")
        a.axhline(0.0, color="k", lw=0.6)
        a.axhline(10.0, color="k", lw=0.6)
        a.set_ylabel(f"u{j + 1} [N]")
        a.set_xlabel("t [s]")
        a.grid(alpha=0.3)
    a = ax[8]
    a.semilogy(np.arange(len(res.costs)), res.costs, ".-", lw=1.0)
    stages = [r.stage for r in res.log]
    for i in range(1, len(stages)):
        if stages[i] != stages[i - 1]:
            a.axvline(i + 0.5, color="tab:red", lw=0.8, ls="--")
    a.set_xlabel("iteration (dashed: next continuation stage)")
    a.set_ylabel("cost")
    a.grid(alpha=0.3, which="both")
    a = ax[9]
    a.plot(res.zs_init[:, 0], res.zs_init[:, 2], color="0.6", lw=1.0)
    a.plot(res.zs[:, 0], res.zs[:, 2], color="tab:blue", lw=1.4)
    for tw, zw, *_ in waypoints or []:
        a.plot(zw[0], zw[2], "o", color="tab:orange", ms=7)
    a.set_xlabel("x [m]")
    a.set_ylabel("y [m]")
    a.set_aspect("equal", adjustable="datalim")
    a.grid(alpha=0.3)
    fig.suptitle(title or f"iLQR: {res.status.name}, {res.iterations} iterations, "
                 f"{res.solve_time:.2f} s, cost {res.cost:.2f}")
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def script_main(name: str, argv=None, *, default_out=None):
    """The body of ``scripts/ilqr_vertical.py`` and ``scripts/ilqr_flip.py``.

    Plans (once), plots the initial guess against the plan and the cost per
    iteration, runs the closed loop (MuJoCo by default) with a Rerun recording,
    plots it, prints the waypoint criteria and writes a JSON summary.
    """
    import argparse
    import json
    from pathlib import Path

    from ..metrics import waypoint_errors
    from ..sim import simulate

    ap = argparse.ArgumentParser(description=f"{name}: iLQR plan executed with TVLQR feedback")
    ap.add_argument("--plant", default="mujoco", choices=["mujoco", "model"])
    ap.add_argument("--mismatch", nargs="*", default=[], help="plant mismatch, k=v (e.g. mass=1.1)")
    ap.add_argument("--disturbance", action="store_true", help="the course disturbance (kicks)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-record", action="store_true", help="skip the Rerun recording")
    ap.add_argument("--quick", action="store_true", help="1 s closed loop, no recording (smoke test)")
    ap.add_argument("--out", type=Path, default=default_out)
    a = ap.parse_args(argv)
    a.out.mkdir(parents=True, exist_ok=True)
    from .base import scenario

    sc = scenario(name)
    res = plan(name)
    print(f"{name}: plan {res.status.name} after {res.iterations} iterations "
          f"(stages {res.stage_iterations}) in {res.solve_time:.2f} s, cost {res.cost:.3f}")
    plot_plan(res, a.out / f"{name}_plan.png", waypoints=sc.waypoints, dt=sc.params.dt)
    record = None if (a.no_record or a.quick) else a.out / f"{name}.rrd"
    traj = simulate(sc, plant=a.plant, disturbance=a.disturbance, mismatch=a.mismatch or None,
                    seed=a.seed, duration=1.0 if a.quick else None, record=record)
    traj.save(a.out / f"{name}.npz")
    from ..plots import plot_trajectory

    plot_trajectory(traj, a.out / f"{name}_closed_loop.png")
    summary = {"scenario": name, "plant": a.plant, "mismatch": a.mismatch, "disturbance": a.disturbance,
               "seed": a.seed, "plan": {"status": res.status.name, "iterations": res.iterations,
                                        "stage_iterations": list(res.stage_iterations),
                                        "solve_time_s": res.solve_time, "cost": res.cost}}
    if not a.quick:
        ev = sc.evaluate(traj)
        summary["passed"] = ev["passed"]
        summary["checks"] = [{k: c[k] for k in ("name", "value", "target", "passed")} for c in ev["checks"]]
        summary["waypoints"] = [{k: w[k] for k in ("time", "position", "angle")} for w in waypoint_errors(traj)]
        print("PASS" if ev["passed"] else "FAIL")
        for c in ev["checks"]:
            print(f"  {c['name']}: {c['value']:.4f} ({c['op']} {c['target']})")
    if record is not None:
        print(f"recording: {record}")
    (a.out / f"{name}.json").write_text(json.dumps(summary, indent=1))
    return summary
