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

__all__ = ["TASKS", "problem", "plan", "tracking", "build", "TRACKING_Q", "TRACKING_R"]

T_FINAL, STEPS = 10.0, 1000
# Diagonal weights on [x, vx, y, vy, theta, omega] at t = 5 s (velocities free) and at T.
WAYPOINT_WEIGHT_MID = (1e4, 0.0, 1e4, 0.0, 1e5, 0.0)
WAYPOINT_WEIGHT_END = (1e4, 1e4, 1e4, 1e4, 1e5, 1e4)
# Waypoint-weight scales of the continuation's easier stages before the real cost.
CONTINUATION = (0.01,)
STAGE_MAX_ITER = 25
# The plan's discretization: RK4 of the analytic model over one control period.  The
# seeds' Euler step is not flyable exactly: its position lags a zero-order-hold
# flight by about v dt / 2, which put the MuJoCo run 5-7 cm off the t = 5 s waypoint.
METHOD = "rk4"
RUNNING_STATE_WEIGHT = (0.1, 0.01, 0.1, 0.01, 1.0, 0.01)
CONTROL_WEIGHT = 0.1
ROTATION_HALF_WIDTH = 0.6  # [s] the nominal attitude changes within 5 s +- this
# TVLQR weights for executing the plan (state deviation [m, m/s, rad, rad/s], thrust [N]).
TRACKING_Q = np.diag([1e3, 1e2, 1e3, 1e2, 1e3, 1e2])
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


def problem(name: str, *, scale: float = 1.0, method: str = METHOD):
    """The optimal control problem of ``name``: ``(model, cost, z0, us_init, waypoints)``.

    ``scale`` multiplies the waypoint weights (the continuation's easier stages).
    """
    from controllers.ilqr import PlanarModel

    p = get_params("ilqr2022")
    wp1, wp2 = TASKS[name]["waypoints"]
    w1 = scale * np.array(WAYPOINT_WEIGHT_MID)
    w2 = scale * np.array(WAYPOINT_WEIGHT_END)
    waypoints = [Waypoint(wp1[0], wp1[1], w1), Waypoint(wp2[0], wp2[1], w2)]
    cost = waypoint_cost(STEPS, p.dt, waypoints, running_state_weight=RUNNING_STATE_WEIGHT,
                         control_weight=[CONTROL_WEIGHT] * 2, u_nominal=np.full(2, p.hover_thrust),
                         z_nominal=_nominal(name, p.dt))
    us_init = np.full((STEPS, 2), p.hover_thrust)
    return PlanarModel(p, method), cost, np.zeros(6), us_init, waypoints


def solve(name: str, *, method: str = METHOD, continuation=CONTINUATION,
          stage_max_iter: int = STAGE_MAX_ITER, **options):
    """Solve the problem of ``name`` afresh (no cache): an :class:`controllers.ilqr.ILQRResult`."""
    from controllers.ilqr import ilqr_continuation

    model, cost, z0, us_init, _ = problem(name, method=method)
    costs = [problem(name, scale=s, method=method)[1] for s in continuation] + [cost]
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
